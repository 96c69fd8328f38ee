//! A serial robot arm from URDF: the chain of movable joints from the root link to the
//! tip, with fixed joints folded into the next origin, and each joint's limits.

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

/// Errors of the robot layer.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RobotError {
    #[error("URDF: {message}")]
    Urdf { message: String },
    #[error("URDF has no root link (every link is some joint's child)")]
    NoRoot,
    #[error("link {link} has {children} child joints; only serial chains are supported")]
    Branched { link: String, children: usize },
    #[error(
        "joint {joint}: type {kind} is not supported (revolute, continuous, prismatic, fixed are)"
    )]
    UnsupportedJoint { joint: String, kind: String },
    #[error("joint {joint}: {message}")]
    InvalidJoint { joint: String, message: String },
    #[error("expected {expected} joint values, got {got}")]
    Dimension { expected: usize, got: usize },
}

/// How a joint moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    Revolute,
    Prismatic,
}

/// One movable joint of the chain.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    pub kind: JointKind,
    /// Pose of the joint frame in the previous joint's (moved) frame, fixed joints folded in.
    pub origin: Isometry3<f64>,
    pub axis: Unit<Vector3<f64>>,
    /// Position limits (rad or m); continuous joints get ±∞.
    pub lower: f64,
    pub upper: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
    pub effort: f64,
}

/// A serial arm.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotModel {
    pub name: String,
    pub joints: Vec<Joint>,
    /// From the last movable joint's frame to the tip link.
    pub tip: Isometry3<f64>,
    pub tip_link: String,
}

/// A URDF origin as an isometry (roll-pitch-yaw as URDF defines it).
pub(crate) fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = *p.xyz;
    let [r, pi, yaw] = *p.rpy;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, pi, yaw),
    )
}

impl RobotModel {
    /// Parses URDF text and extracts the chain from the root link to the single leaf.
    pub fn from_urdf(text: &str) -> Result<Self, RobotError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| RobotError::Urdf {
            message: e.to_string(),
        })?;
        let children: std::collections::HashSet<&str> =
            robot.joints.iter().map(|j| j.child.link.as_str()).collect();
        let root = robot
            .links
            .iter()
            .map(|l| l.name.as_str())
            .find(|l| !children.contains(l))
            .ok_or(RobotError::NoRoot)?;
        let mut joints = Vec::new();
        let mut pending = Isometry3::identity();
        let mut link = root.to_string();
        loop {
            let next: Vec<&urdf_rs::Joint> = robot
                .joints
                .iter()
                .filter(|j| j.parent.link == link)
                .collect();
            match next.len() {
                0 => break,
                1 => {}
                n => return Err(RobotError::Branched { link, children: n }),
            }
            let j = next[0];
            let origin = pending * pose(&j.origin);
            let axis = Vector3::from(*j.axis.xyz);
            let kind = match j.joint_type {
                urdf_rs::JointType::Fixed => {
                    pending = origin;
                    link = j.child.link.clone();
                    continue;
                }
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    JointKind::Revolute
                }
                urdf_rs::JointType::Prismatic => JointKind::Prismatic,
                ref other => {
                    return Err(RobotError::UnsupportedJoint {
                        joint: j.name.clone(),
                        kind: format!("{other:?}"),
                    })
                }
            };
            let invalid = |message: &str| RobotError::InvalidJoint {
                joint: j.name.clone(),
                message: message.to_string(),
            };
            let axis = Unit::try_new(axis, 1e-9).ok_or_else(|| invalid("zero axis"))?;
            let (lower, upper) = if j.joint_type == urdf_rs::JointType::Continuous {
                (f64::NEG_INFINITY, f64::INFINITY)
            } else {
                (j.limit.lower, j.limit.upper)
            };
            // Written positively so NaN limits fail too.
            let valid = lower <= upper && j.limit.velocity > 0.0;
            if !valid {
                return Err(invalid("needs lower ≤ upper and a positive velocity limit"));
            }
            joints.push(Joint {
                name: j.name.clone(),
                kind,
                origin,
                axis,
                lower,
                upper,
                velocity: j.limit.velocity,
                effort: j.limit.effort,
            });
            pending = Isometry3::identity();
            link = j.child.link.clone();
        }
        Ok(Self {
            name: robot.name,
            joints,
            tip: pending,
            tip_link: link,
        })
    }

    /// The chain's first `joints` joints, its tip at the origin of the next joint.
    ///
    /// ```
    /// # use posebridge::robot::model::RobotModel;
    /// let arm = RobotModel::from_urdf(include_str!("../../robots/ur5e.urdf")).unwrap();
    /// assert_eq!(arm.truncated(3).dof(), 3);
    /// assert_eq!(arm.truncated(6), arm); // the whole chain is itself
    /// ```
    pub fn truncated(&self, joints: usize) -> RobotModel {
        if joints >= self.dof() {
            return self.clone();
        }
        RobotModel {
            name: self.name.clone(),
            joints: self.joints[..joints].to_vec(),
            tip: self.joints[joints].origin,
            tip_link: format!("{}:origin", self.joints[joints].name),
        }
    }

    /// Joints in the chain.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// The joint names, base first.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().map(|j| j.name.as_str()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_ur5e_is_a_six_joint_chain() {
        let m = RobotModel::from_urdf(include_str!("../../robots/ur5e.urdf")).unwrap();
        assert_eq!(m.dof(), 6);
        assert_eq!(m.joint_names()[2], "elbow_joint");
        assert_eq!(m.tip_link, "tool0");
        assert!(
            (m.tip.translation.vector.z - 0.0996).abs() < 1e-12,
            "fixed tool joint folded into the tip"
        );
        // The elbow's ±180° as written in the URDF (6 decimals).
        let elbow = &m.joints[2];
        assert!((elbow.upper - std::f64::consts::PI).abs() < 1e-6 && elbow.lower == -elbow.upper);
    }

    #[test]
    fn branched_and_broken_urdfs_are_refused() {
        let branched = r#"<robot name="b"><link name="a"/><link name="b"/><link name="c"/>
            <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
            <joint name="j2" type="revolute"><parent link="a"/><child link="c"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#;
        assert!(matches!(
            RobotModel::from_urdf(branched),
            Err(RobotError::Branched { children: 2, .. })
        ));
        let bad_limits = r#"<robot name="b"><link name="a"/><link name="b"/>
            <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><limit lower="1" upper="-1" effort="1" velocity="1"/></joint></robot>"#;
        assert!(matches!(
            RobotModel::from_urdf(bad_limits),
            Err(RobotError::InvalidJoint { .. })
        ));
        assert!(matches!(
            RobotModel::from_urdf("<robot"),
            Err(RobotError::Urdf { .. })
        ));
    }
}
