//! A robot hand's URDF tree and its forward kinematics.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::robot::model::{pose, RobotError};

/// A 3-vector (m).
pub(crate) type V = Vector3<f64>;

/// One revolute joint of the tree.
#[derive(Clone, Debug, PartialEq)]
struct TreeJoint {
    name: String,
    parent: Option<usize>,
    /// Index of the link this joint moves.
    child: String,
    origin: Isometry3<f64>,
    axis: Unit<V>,
    /// The actuated joint this one follows (index, multiplier), or its own actuated index.
    drive: Drive,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Drive {
    Actuated(usize),
    Mimic(usize, f64),
    Fixed,
}

/// An actuated joint's limits.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct HandJoint {
    pub name: String,
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
}

/// A robot hand.
#[derive(Clone, Debug, PartialEq)]
pub struct HandModel {
    pub name: String,
    /// The actuated joints, in URDF order.
    pub joints: Vec<HandJoint>,
    tree: Vec<TreeJoint>,
    /// For thumb, index, middle, ring, pinky: the tree index of the middle joint's link
    /// (the second bone's start) and of the tip link.
    fingers: [(usize, usize); 5],
}

pub(crate) const FINGER_NAMES: [&str; 5] = ["thumb", "index", "middle", "ring", "pinky"];

impl HandModel {
    /// Parses a hand URDF: a tree from the palm; every finger `f` has a link `f_tip`, and a
    /// joint `f_ip` (thumb) or `f_pip` whose frame starts the finger's last bone.
    pub fn from_urdf(text: &str) -> Result<Self, RobotError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| RobotError::Urdf {
            message: e.to_string(),
        })?;
        let by_child: HashMap<&str, usize> = robot
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.child.link.as_str(), i))
            .collect();
        // Actuated joints: revolute without mimic, in file order.
        let mut joints = Vec::new();
        let mut actuated = HashMap::new();
        for j in &robot.joints {
            let revolute = matches!(j.joint_type, urdf_rs::JointType::Revolute);
            if revolute && j.mimic.is_none() {
                let valid = j.limit.lower <= j.limit.upper && j.limit.velocity > 0.0;
                if !valid {
                    return Err(RobotError::InvalidJoint {
                        joint: j.name.clone(),
                        message: "needs lower ≤ upper and a positive velocity limit".into(),
                    });
                }
                actuated.insert(j.name.clone(), joints.len());
                joints.push(HandJoint {
                    name: j.name.clone(),
                    lower: j.limit.lower,
                    upper: j.limit.upper,
                    velocity: j.limit.velocity,
                });
            }
        }
        let mut tree = Vec::with_capacity(robot.joints.len());
        for j in &robot.joints {
            let drive = match (&j.joint_type, &j.mimic) {
                (urdf_rs::JointType::Fixed, _) => Drive::Fixed,
                (urdf_rs::JointType::Revolute, None) => Drive::Actuated(actuated[&j.name]),
                (urdf_rs::JointType::Revolute, Some(m)) => {
                    let k = *actuated
                        .get(&m.joint)
                        .ok_or_else(|| RobotError::InvalidJoint {
                            joint: j.name.clone(),
                            message: format!("mimics {}, which is not an actuated joint", m.joint),
                        })?;
                    Drive::Mimic(k, m.multiplier.unwrap_or(1.0))
                }
                (other, _) => {
                    return Err(RobotError::UnsupportedJoint {
                        joint: j.name.clone(),
                        kind: format!("{other:?}"),
                    })
                }
            };
            let axis = Unit::try_new(V::from(*j.axis.xyz), 1e-9).unwrap_or(V::x_axis());
            tree.push(TreeJoint {
                name: j.name.clone(),
                parent: by_child.get(j.parent.link.as_str()).copied(),
                child: j.child.link.clone(),
                origin: pose(&j.origin),
                axis,
                drive,
            });
        }
        let link = |name: &str| {
            tree.iter()
                .position(|j| j.child == name)
                .ok_or_else(|| RobotError::Urdf {
                    message: format!("hand URDF has no link {name}"),
                })
        };
        let joint = |name: &str| {
            tree.iter()
                .position(|j| j.name == name)
                .ok_or_else(|| RobotError::Urdf {
                    message: format!("hand URDF has no joint {name}"),
                })
        };
        let mut fingers = [(0, 0); 5];
        for (k, f) in FINGER_NAMES.iter().enumerate() {
            let middle = if *f == "thumb" { "thumb_ip" } else { "" };
            let middle = if middle.is_empty() {
                joint(&format!("{f}_pip"))?
            } else {
                joint(middle)?
            };
            fingers[k] = (middle, link(&format!("{f}_tip"))?);
        }
        Ok(Self {
            name: robot.name,
            joints,
            tree,
            fingers,
        })
    }

    /// Actuated joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Every tree joint's child-link frame in the palm frame.
    fn frames(&self, q: &[f64]) -> Vec<Isometry3<f64>> {
        let mut out: Vec<Isometry3<f64>> = Vec::with_capacity(self.tree.len());
        for j in &self.tree {
            let parent = j.parent.map(|p| out[p]).unwrap_or_else(Isometry3::identity);
            let angle = match j.drive {
                Drive::Actuated(k) => q[k],
                Drive::Mimic(k, m) => q[k] * m,
                Drive::Fixed => 0.0,
            };
            let turn = UnitQuaternion::from_axis_angle(&j.axis, angle);
            out.push(parent * j.origin * Isometry3::from_parts(Translation3::identity(), turn));
        }
        out
    }

    /// The palm → middle-joint and palm → tip points of each finger (thumb first), the
    /// vectors the optimiser matches.
    pub fn keypoints(&self, q: &[f64]) -> [[Point3<f64>; 2]; 5] {
        let f = self.frames(q);
        self.fingers.map(|(m, t)| {
            [
                f[m].translation.vector.into(),
                f[t].translation.vector.into(),
            ]
        })
    }

    /// Clamps into the joint limits.
    pub fn clamp(&self, q: &mut [f64]) {
        for (v, j) in q.iter_mut().zip(&self.joints) {
            *v = if v.is_finite() {
                v.clamp(j.lower, j.upper)
            } else {
                (j.lower + j.upper) / 2.0
            };
        }
    }

    pub(crate) fn index_of(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }
}
