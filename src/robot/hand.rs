//! Robot hands: a URDF tree (a palm with a chain per finger, mimic joints allowed), its
//! forward kinematics, and the two retargeting modes from 21 hand landmarks:
//! direct angles from the landmark geometry, and a vector optimiser in the manner of
//! dex-retargeting (palm → fingertip and palm → middle-joint vectors, scaled, Huber loss,
//! a ‖q − q_prev‖² regulariser, joint-limit bounds, warm start).
//!
//! The robot's palm frame and the human's are matched by construction: origin at the
//! wrist, y along the middle finger's metacarpal, x towards the index finger, z = x × y
//! out of the palm, flexion curling towards +z. That is a right hand; a left hand is
//! mirrored in x first. (MediaPipe labels assume a mirrored image: on a plain camera
//! image its `Left` is the person's right hand.)

use crate::pose::topology::Side;
use std::collections::HashMap;
use std::path::Path;

use nalgebra::{DMatrix, DVector, Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::model::{pose, RobotError};
use crate::hands::topology::FINGERS;

type V = Vector3<f64>;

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
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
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

const FINGER_NAMES: [&str; 5] = ["thumb", "index", "middle", "ring", "pinky"];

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

    fn index_of(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }
}

/// The human hand's palm frame from 21 landmarks (metres or any consistent unit):
/// origin at the wrist, y towards the middle MCP, x towards the index MCP (made
/// perpendicular), z = x × y. `mirror` flips x, for the other hand. `None` when degenerate.
pub fn palm_frame(lm: &[V; 21], mirror: bool) -> Option<Isometry3<f64>> {
    let y = (lm[9] - lm[0]).try_normalize(1e-9)?;
    let side = lm[5] - lm[17];
    let x = (side - y * side.dot(&y)).try_normalize(1e-9)?;
    let x = if mirror { -x } else { x };
    let z = x.cross(&y);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Some(Isometry3::from_parts(
        Translation3::from(lm[0]),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// The landmarks in the palm frame.
pub fn in_palm(lm: &[V; 21], frame: &Isometry3<f64>) -> [V; 21] {
    let inv = frame.inverse();
    lm.map(|p| inv.transform_point(&Point3::from(p)).coords)
}

fn angle(a: &V, b: &V) -> f64 {
    a.angle(b)
}

/// Direct angles (mode a): each joint from the landmark geometry in the palm frame.
/// - `<f>_mcp`: the proximal phalanx's elevation out of the palm plane (towards +z);
/// - `<f>_pip`: the angle between the proximal phalanx and the chord PIP → tip (the robot's
///   second bone spans the human's middle and distal phalanges);
/// - `thumb_mcp`, `thumb_ip`: the same along CMC → MCP → IP → tip;
/// - `thumb_opposition`: how far the thumb's metacarpal has swung in front of the palm
///   (towards +z), about the palm's y axis;
/// - `finger_spread`: half the angle between the index and pinky proximal phalanges in the
///   palm plane, less their rest splay.
///
/// Joints the model does not name are left at `q0`.
pub fn direct_angles(model: &HandModel, palm: &[V; 21], q0: &[f64]) -> Vec<f64> {
    let mut q = q0.to_vec();
    let mut set = |name: &str, v: f64| {
        if let Some(i) = model.index_of(name) {
            q[i] = v;
        }
    };
    for (f, chain) in FINGER_NAMES.iter().zip(FINGERS) {
        let [a, b, c, tip] = chain;
        if *f == "thumb" {
            set(
                "thumb_mcp",
                angle(&(palm[b] - palm[a]), &(palm[c] - palm[b])),
            );
            set(
                "thumb_ip",
                angle(&(palm[c] - palm[b]), &(palm[tip] - palm[c])),
            );
            let meta = palm[b] - palm[a];
            // The swing of the metacarpal about y, from the palm plane towards +z.
            set("thumb_opposition", meta.z.atan2(meta.x.abs().max(1e-9)));
        } else {
            // Flexion out of the palm plane (valid to 90°, past the joints' 1.6 rad).
            let v = palm[b] - palm[a];
            set(&format!("{f}_mcp"), v.z.atan2(v.x.hypot(v.y)));
            set(
                &format!("{f}_pip"),
                angle(&(palm[b] - palm[a]), &(palm[tip] - palm[b])),
            );
        }
    }
    let planar = |v: V| V::new(v.x, v.y, 0.0);
    let (index, pinky) = (planar(palm[6] - palm[5]), planar(palm[18] - palm[17]));
    set(
        "finger_spread",
        (angle(&index, &pinky) / 2.0 - REST_SPLAY).max(0.0),
    );
    model.clamp(&mut q);
    q
}

/// Half the angle between the index and pinky proximal phalanges that counts as no spread.
/// The robot's fingers are parallel at zero spread, so this is zero; a deployment whose
/// operators rest with splayed fingers can raise it.
const REST_SPLAY: f64 = 0.0;

/// Vector-optimiser settings (dex-retargeting's defaults).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
pub struct OptimiserOptions {
    /// Huber loss δ, metres.
    pub huber_delta: f64,
    /// Weight of ‖q − q_prev‖².
    pub regulariser: f64,
    pub max_iterations: usize,
}

impl Default for OptimiserOptions {
    fn default() -> Self {
        Self {
            huber_delta: 0.02,
            regulariser: 4e-3,
            max_iterations: 30,
        }
    }
}

/// The human's palm → middle-joint and palm → tip vectors, scaled to the robot's size.
pub fn human_targets(palm: &[V; 21], scale: f64) -> [[V; 2]; 5] {
    let mut out = [[V::zeros(); 2]; 5];
    for (k, chain) in FINGERS.iter().enumerate() {
        // The robot's middle joint is the human PIP (IP for the thumb).
        let middle = if k == 0 { chain[2] } else { chain[1] };
        out[k] = [palm[middle] * scale, palm[chain[3]] * scale];
    }
    out
}

/// The scale from the human hand to the robot's: the ratio of wrist → middle tip lengths.
pub fn hand_scale(model: &HandModel, palm: &[V; 21]) -> f64 {
    let q = vec![0.0; model.dof()];
    let robot = model.keypoints(&q)[2][1].coords.norm();
    let human: f64 = FINGERS[2]
        .iter()
        .fold((palm[0], 0.0), |(prev, sum), &i| {
            (palm[i], sum + (palm[i] - prev).norm())
        })
        .1;
    if human > 1e-6 {
        robot / human
    } else {
        1.0
    }
}

/// The vector optimiser (mode b): minimises Σ Huber_δ(‖target − robot(q)‖) + λ‖q − q_prev‖²
/// over the joint limits, by projected Gauss–Newton with Huber weights (iteratively
/// reweighted least squares), starting from `q_prev`. Returns q and the final loss.
pub fn optimise(
    model: &HandModel,
    targets: &[[V; 2]; 5],
    q_prev: &[f64],
    options: &OptimiserOptions,
) -> (Vec<f64>, f64) {
    let n = model.dof();
    let mut q = q_prev.to_vec();
    model.clamp(&mut q);
    let residuals = |q: &[f64]| -> Vec<V> {
        let k = model.keypoints(q);
        let mut r = Vec::with_capacity(10);
        for f in 0..5 {
            for p in 0..2 {
                r.push(k[f][p].coords - targets[f][p]);
            }
        }
        r
    };
    let loss = |r: &[V], q: &[f64]| -> f64 {
        let d = options.huber_delta;
        let data: f64 = r
            .iter()
            .map(|v| {
                let e = v.norm();
                if e <= d {
                    0.5 * e * e
                } else {
                    d * (e - 0.5 * d)
                }
            })
            .sum();
        let reg: f64 = q.iter().zip(q_prev).map(|(a, b)| (a - b) * (a - b)).sum();
        data + options.regulariser * reg
    };
    let mut r = residuals(&q);
    let mut best = loss(&r, &q);
    let h = 1e-6;
    for _ in 0..options.max_iterations {
        // Huber weights per vector.
        let w: Vec<f64> = r
            .iter()
            .map(|v| {
                let e = v.norm();
                if e <= options.huber_delta {
                    1.0
                } else {
                    options.huber_delta / e
                }
            })
            .collect();
        let mut j = DMatrix::<f64>::zeros(30, n);
        for c in 0..n {
            let mut qh = q.clone();
            qh[c] += h;
            let rh = residuals(&qh);
            for (i, (a, b)) in rh.iter().zip(&r).enumerate() {
                let d = (a - b) / h * w[i].sqrt();
                for k in 0..3 {
                    j[(i * 3 + k, c)] = d[k];
                }
            }
        }
        let mut e = DVector::<f64>::zeros(30);
        for (i, v) in r.iter().enumerate() {
            for k in 0..3 {
                e[i * 3 + k] = v[k] * w[i].sqrt();
            }
        }
        let lambda = options.regulariser;
        let mut a = j.transpose() * &j;
        for c in 0..n {
            a[(c, c)] += lambda + 1e-9;
        }
        let reg = DVector::from_iterator(n, q.iter().zip(q_prev).map(|(a, b)| a - b));
        let g = j.transpose() * e + reg * lambda;
        let Some(step) = a.lu().solve(&(-g)) else {
            break;
        };
        let mut next: Vec<f64> = q.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
        model.clamp(&mut next);
        let rn = residuals(&next);
        let ln = loss(&rn, &next);
        if ln >= best - 1e-12 {
            break;
        }
        q = next;
        r = rn;
        best = ln;
    }
    (q, best)
}

/// `robots/hands/<name>.toml`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HandConfig {
    pub urdf: String,
    pub home: Vec<f64>,
    pub acceleration: Vec<f64>,
}

/// A loaded robot hand.
#[derive(Clone, Debug)]
pub struct RobotHand {
    pub name: String,
    pub model: HandModel,
    pub config: HandConfig,
}

impl RobotHand {
    /// Loads `dir/<name>.toml` and its URDF, checked against each other.
    pub fn load(dir: &Path, name: &str) -> Result<Self, RobotError> {
        let (config, urdf): (HandConfig, String) =
            super::registry::read_config(dir, name, |c: &HandConfig| &c.urdf)?;
        let model = HandModel::from_urdf(&urdf)?;
        let n = model.dof();
        let sized = config.home.len() == n && config.acceleration.len() == n;
        let positive = config
            .acceleration
            .iter()
            .all(|a| a.is_finite() && *a > 0.0);
        let within = config
            .home
            .iter()
            .zip(&model.joints)
            .all(|(q, j)| (j.lower..=j.upper).contains(q));
        if !(sized && positive && within) {
            return Err(RobotError::InvalidJoint {
                joint: name.to_string(),
                message: format!(
                    "home and acceleration need {n} values each, accelerations > 0, home within the limits"
                ),
            });
        }
        Ok(Self {
            name: name.to_string(),
            model,
            config,
        })
    }

    /// The governor for this hand, starting at home at rest (the one constructor,
    /// [`crate::safety::governor::Governor::new`]; jerk 10 × acceleration, stops at the
    /// acceleration limit).
    pub fn governor(&self) -> crate::safety::governor::Governor {
        use crate::safety::governor::{Governor, GovernorOptions, JointLimits, JointState};
        let limits = self
            .model
            .joints
            .iter()
            .zip(&self.config.acceleration)
            .map(|(j, &a)| JointLimits {
                lower: j.lower,
                upper: j.upper,
                velocity: j.velocity,
                acceleration: a,
                jerk: 10.0 * a,
                stop_deceleration: a,
            })
            .collect();
        Governor::new(
            limits,
            GovernorOptions::default(),
            &JointState::at_rest(self.config.home.clone()),
        )
    }

    /// The governor resuming from a stateless request's `previous` hand command (home at
    /// rest without one); a previous state of the wrong length, non-finite or outside the
    /// limits is an error, never repaired.
    pub fn resume(
        &self,
        previous: Option<&crate::safety::governor::JointState>,
    ) -> Result<crate::safety::governor::Governor, crate::safety::governor::StateError> {
        let mut g = self.governor();
        if let Some(p) = previous {
            crate::safety::governor::check_state(g.limits(), p)?;
            g.anchor(p);
        }
        Ok(g)
    }
}

/// How a robot hand follows a human hand.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum HandMode {
    /// Joint angles from the landmark geometry.
    Direct,
    /// The vector optimiser (warm-started from the last command).
    #[default]
    Vector,
}

impl HandMode {
    /// The mode by name, `""` for the default.
    ///
    /// ```
    /// use posebridge::robot::hand::HandMode;
    /// assert_eq!(HandMode::parse(""), Some(HandMode::Vector));
    /// assert_eq!(HandMode::parse("direct"), Some(HandMode::Direct));
    /// assert_eq!(HandMode::parse("Direct"), None);
    /// ```
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "" | "vector" => Some(HandMode::Vector),
            "direct" => Some(HandMode::Direct),
            _ => None,
        }
    }
}

/// The person's hand by name (`""` for the default, right).
///
/// ```
/// use posebridge::{pose::topology::Side, robot::hand::parse_side};
/// assert_eq!((parse_side(""), parse_side("left"), parse_side("middle")), (Some(Side::Right), Some(Side::Left), None));
/// ```
pub fn parse_side(name: &str) -> Option<Side> {
    match name {
        "" | "right" => Some(Side::Right),
        "left" => Some(Side::Left),
        _ => None,
    }
}

/// Below this hand flag the robot hand holds.
pub const MIN_HAND_SCORE: f32 = 0.5;

/// A governed command for `hand` from one human hand's world landmarks (metres).
/// `side` is the human hand's (a left hand is mirrored onto the right-handed robot). A low hand score, degenerate landmarks or anything non-finite holds every joint.
pub fn hand_command(
    hand: &RobotHand,
    mode: HandMode,
    world: &[[f32; 3]],
    score: f32,
    side: Side,
    governor: &mut crate::safety::governor::Governor,
    dt: Option<f64>,
) -> super::retarget::Command {
    let left = side == Side::Left;
    let n = hand.model.dof();
    let names: Vec<String> = hand.model.joints.iter().map(|j| j.name.clone()).collect();
    let lm: Option<[V; 21]> = (world.len() == 21).then(|| {
        std::array::from_fn(|i| V::new(world[i][0] as f64, world[i][1] as f64, world[i][2] as f64))
    });
    let palm = lm
        .filter(|l| l.iter().all(|p| p.iter().all(|v| v.is_finite())))
        .and_then(|l| palm_frame(&l, left).map(|f| in_palm(&l, &f)));
    let confident = score >= MIN_HAND_SCORE;
    let targets = match palm {
        Some(p) if confident => {
            let current = governor.state().positions.clone();
            match mode {
                HandMode::Direct => direct_angles(&hand.model, &p, &current),
                HandMode::Vector => {
                    let scale = hand_scale(&hand.model, &p);
                    optimise(
                        &hand.model,
                        &human_targets(&p, scale),
                        &current,
                        &OptimiserOptions::default(),
                    )
                    .0
                }
            }
        }
        _ => vec![f64::NAN; n],
    };
    let out = governor.step(&targets, &vec![confident; n], dt.unwrap_or(0.0));
    super::retarget::assemble(&hand.name, names, out, &[])
}

/// Every robot hand in `dir` (`robots/hands/`), by name; a missing directory is none.
pub fn load_hands(dir: &Path) -> Result<std::collections::BTreeMap<String, RobotHand>, RobotError> {
    let mut out = std::collections::BTreeMap::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    for name in super::registry::config_names(dir)? {
        out.insert(name.clone(), RobotHand::load(dir, &name)?);
    }
    Ok(out)
}
