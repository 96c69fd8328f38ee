//! The robots a server knows: each `robots/<name>.toml` names a URDF and adds what URDF
//! lacks (acceleration limits, a home pose, the human→robot mapping). Users add a robot
//! by dropping both files in the robots directory; nothing is compiled in.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::model::{RobotError, RobotModel};
use crate::pose::topology::Side;

/// A human arm angle a robot joint can follow (conventions in [`crate::robot::human`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum HumanAngle {
    Flexion,
    Abduction,
    InternalRotation,
    ElbowFlexion,
    /// Needs the hand's index and pinky keypoints.
    WristFlexion,
    WristDeviation,
    WristPronation,
    /// Thumb-to-index distance in metres, for a gripper (0 closed).
    GripAperture,
}

impl HumanAngle {
    /// Whether the angle is read with atan2, so that `angle + 2π` is the same pose (the
    /// mapped target then has equivalents `2π · scale` apart).
    pub fn is_periodic(self) -> bool {
        matches!(
            self,
            HumanAngle::Flexion
                | HumanAngle::InternalRotation
                | HumanAngle::WristFlexion
                | HumanAngle::WristPronation
        )
    }
}

/// One mapped joint: `target = offset + sign · scale · angle`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct JointMapping {
    pub joint: String,
    pub angle: HumanAngle,
    pub sign: f64,
    #[serde(default)]
    pub offset: f64,
    #[serde(default = "one")]
    pub scale: f64,
}

fn one() -> f64 {
    1.0
}

/// `robots/<name>.toml`.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    pub urdf: String,
    /// Which human arm drives the robot.
    pub arm: Side,
    pub home: Vec<f64>,
    pub acceleration: Vec<f64>,
    /// rad/s³ per joint; default 10 × `acceleration` (full acceleration in 0.1 s).
    #[serde(default)]
    pub jerk: Option<Vec<f64>>,
    /// rad/s² per joint for e-stops (the watchdog brakes within `acceleration`); one value for every joint, or one
    /// per joint; default `acceleration`.
    #[serde(default)]
    pub stop_deceleration: Option<PerJoint>,
    /// rad: commanded-vs-measured divergence at which a session holds (`tracking_error`).
    #[serde(default = "default_tracking_error")]
    pub max_tracking_error: f64,
    pub mapping: Vec<JointMapping>,
    /// Cartesian mode, when the robot offers it.
    #[serde(default)]
    pub cartesian: Option<CartesianConfig>,
    /// Zones the tool and the elbow must stay out of (base frame).
    #[serde(default)]
    pub keep_out: Vec<KeepOut>,
}

fn default_tracking_error() -> f64 {
    0.2
}

/// One value for every joint, or one per joint.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(untagged)]
pub enum PerJoint {
    All(f64),
    Each(Vec<f64>),
}

/// A region the robot's tool and elbow keep out of, in the base frame (m).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum KeepOut {
    /// The half-space `normal · x < offset` is forbidden (a table: normal up, offset its
    /// height). `normal` need not be unit length.
    Plane { normal: [f64; 3], offset: f64 },
    /// An axis-aligned box between two corners.
    Box { min: [f64; 3], max: [f64; 3] },
}

/// Cartesian mode: the tip target is `origin + scale · rotation · (wrist − shoulder)`, the
/// human vector taken in the torso frame (x person's left, y down, z backward).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct CartesianConfig {
    /// Robot base axes in torso coordinates, one row per robot axis.
    pub rotation: [[f64; 3]; 3],
    /// The base-frame point the human shoulder maps to (m).
    pub origin: [f64; 3],
    /// Human reach → robot reach.
    pub scale: f64,
    /// The IK solves for this joint's origin with the joints before it; it and the joints
    /// after it (a gripper, say) follow their mappings. Default: the whole chain to the tip.
    #[serde(default)]
    pub tip_joint: Option<String>,
    /// The tool point in `tip_joint`'s frame (m).
    #[serde(default)]
    pub tip_offset: [f64; 3],
}

/// A loaded robot.
#[derive(Clone, Debug)]
pub struct Robot {
    pub name: String,
    pub model: RobotModel,
    pub config: RobotConfig,
    /// Per joint, rad/s³ (`config.jerk` or its default).
    pub jerk: Vec<f64>,
    /// Per joint, rad/s² (`config.stop_deceleration` or its default).
    pub stop_deceleration: Vec<f64>,
    /// Per joint, its mapping (index into `config.mapping`), if any.
    pub mapped: Vec<Option<usize>>,
    /// The chain Cartesian mode solves for (its first joints; see `tip_joint`).
    pub ik_model: Option<RobotModel>,
    /// The URDF text as loaded, for clients that draw the robot (the operator console).
    pub urdf: String,
}

/// One joint as listed.
#[derive(Clone, Debug, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JointInfo {
    pub name: String,
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
    pub acceleration: f64,
    pub home: f64,
}

/// A robot as `GET /v1/robots` and the gRPC `ListRobots` describe it.
#[derive(Clone, Debug, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RobotInfo {
    pub name: String,
    /// The human arm that drives it.
    pub arm: Side,
    pub modes: Vec<&'static str>,
    pub joints: Vec<JointInfo>,
    pub mapping: Vec<JointMapping>,
}

fn invalid(robot: &str, message: String) -> RobotError {
    RobotError::InvalidJoint {
        joint: robot.to_string(),
        message,
    }
}

impl Robot {
    /// Loads `dir/<name>.toml` and the URDF it names, and checks them against each other.
    pub fn load(dir: &Path, name: &str) -> Result<Self, RobotError> {
        let (config, urdf): (RobotConfig, String) =
            read_config(dir, name, |c: &RobotConfig| &c.urdf)?;
        let model = RobotModel::from_urdf(&urdf)?;
        let n = model.dof();
        if config.home.len() != n || config.acceleration.len() != n {
            return Err(invalid(
                name,
                format!("home and acceleration need {n} values each"),
            ));
        }
        if let Some(a) = config
            .acceleration
            .iter()
            .find(|a| !(a.is_finite() && **a > 0.0))
        {
            return Err(invalid(name, format!("acceleration {a} must be positive")));
        }
        for (q, j) in config.home.iter().zip(&model.joints) {
            if !(j.lower..=j.upper).contains(q) {
                return Err(invalid(
                    &j.name,
                    format!("home {q} is outside [{}, {}]", j.lower, j.upper),
                ));
            }
        }
        let jerk = config
            .jerk
            .clone()
            .unwrap_or_else(|| config.acceleration.iter().map(|a| 10.0 * a).collect());
        let stop_deceleration = match &config.stop_deceleration {
            None => config.acceleration.clone(),
            Some(PerJoint::All(v)) => vec![*v; n],
            Some(PerJoint::Each(v)) => v.clone(),
        };
        for (what, values) in [("jerk", &jerk), ("stop_deceleration", &stop_deceleration)] {
            if values.len() != n || values.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(invalid(
                    name,
                    format!("{what} needs {n} positive values (or one, for stop_deceleration)"),
                ));
            }
        }
        if !(config.max_tracking_error.is_finite() && config.max_tracking_error > 0.0) {
            return Err(invalid(
                name,
                "max_tracking_error must be positive".to_string(),
            ));
        }
        for (k, zone) in config.keep_out.iter().enumerate() {
            let ok = match zone {
                KeepOut::Plane { normal, offset } => {
                    offset.is_finite()
                        && normal.iter().all(|v| v.is_finite())
                        && normal.iter().map(|v| v * v).sum::<f64>() > 1e-12
                }
                KeepOut::Box { min, max } => min
                    .iter()
                    .zip(max)
                    .all(|(a, b)| a.is_finite() && b.is_finite() && a < b),
            };
            if !ok {
                return Err(invalid(
                    name,
                    format!("keep_out[{k}] needs a finite non-zero normal, or min < max"),
                ));
            }
        }
        if let Some(j) = model
            .joints
            .iter()
            .find(|j| !(j.velocity.is_finite() && j.velocity > 0.0))
        {
            return Err(invalid(
                &j.name,
                "the URDF's velocity limit must be positive".to_string(),
            ));
        }
        if let Some(c) = &config.cartesian {
            let r = nalgebra::Matrix3::from_fn(|i, j| c.rotation[i][j]);
            let orthonormal = (r * r.transpose() - nalgebra::Matrix3::identity()).norm() < 1e-6
                && (r.determinant() - 1.0).abs() < 1e-6;
            let valid = orthonormal
                && c.tip_offset.iter().all(|v| v.is_finite())
                && c.scale.is_finite()
                && c.scale > 0.0
                && c.origin.iter().all(|v| v.is_finite());
            if !valid {
                return Err(invalid(name, "cartesian needs a rotation (orthonormal, det 1), a positive scale and a finite origin".to_string()));
            }
        }
        let ik_model = match config
            .cartesian
            .as_ref()
            .map(|c| (&c.tip_joint, c.tip_offset))
        {
            None => None,
            Some((None, _)) => Some(model.clone()),
            Some((Some(tip), offset)) => {
                let k = model
                    .joints
                    .iter()
                    .position(|j| &j.name == tip)
                    .filter(|k| *k > 0)
                    .ok_or_else(|| {
                        invalid(
                            name,
                            format!("tip_joint {tip} is not a joint after the first"),
                        )
                    })?;
                let mut chain = model.truncated(k);
                chain.tip *= nalgebra::Translation3::from(nalgebra::Vector3::from(offset));
                Some(chain)
            }
        };
        let mut mapped = vec![None; n];
        for (k, m) in config.mapping.iter().enumerate() {
            let i = model
                .joints
                .iter()
                .position(|j| j.name == m.joint)
                .ok_or_else(|| invalid(name, format!("mapping names unknown joint {}", m.joint)))?;
            if !(m.sign.is_finite() && m.offset.is_finite() && m.scale.is_finite()) {
                return Err(invalid(
                    &m.joint,
                    "mapping values must be finite".to_string(),
                ));
            }
            mapped[i] = Some(k);
        }
        Ok(Self {
            name: name.to_string(),
            model,
            config,
            jerk,
            stop_deceleration,
            mapped,
            ik_model,
            urdf,
        })
    }

    /// The robot's description for clients.
    pub fn info(&self) -> RobotInfo {
        RobotInfo {
            name: self.name.clone(),
            arm: self.config.arm,
            modes: if self.config.cartesian.is_some() {
                vec!["joint", "cartesian"]
            } else {
                vec!["joint"]
            },
            joints: self
                .model
                .joints
                .iter()
                .zip(&self.config.acceleration)
                .zip(&self.config.home)
                .map(|((j, &acceleration), &home)| JointInfo {
                    name: j.name.clone(),
                    lower: j.lower,
                    upper: j.upper,
                    velocity: j.velocity,
                    acceleration,
                    home,
                })
                .collect(),
            mapping: self.config.mapping.clone(),
        }
    }
}

/// Reads `dir/<name>.toml` and the URDF file it names (`urdf_of`).
pub(crate) fn read_config<T: serde::de::DeserializeOwned>(
    dir: &Path,
    name: &str,
    urdf_of: impl Fn(&T) -> &String,
) -> Result<(T, String), RobotError> {
    let read = |file: &str| {
        std::fs::read_to_string(dir.join(file)).map_err(|e| RobotError::Urdf {
            message: format!("{file}: {e}"),
        })
    };
    let config: T =
        toml::from_str(&read(&format!("{name}.toml"))?).map_err(|e| RobotError::Urdf {
            message: format!("{name}.toml: {e}"),
        })?;
    let urdf = read(urdf_of(&config))?;
    Ok((config, urdf))
}

/// The `<name>` of every `<name>.toml` in `dir`, sorted.
pub(crate) fn config_names(dir: &Path) -> Result<Vec<String>, RobotError> {
    let entries = std::fs::read_dir(dir).map_err(|e| RobotError::Urdf {
        message: format!("{}: {e}", dir.display()),
    })?;
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            e.file_name()
                .to_str()
                .and_then(|n| n.strip_suffix(".toml"))
                .map(str::to_string)
        })
        .collect();
    names.sort();
    Ok(names)
}

/// Every robot in a directory, by name.
#[derive(Clone, Debug, Default)]
pub struct RobotRegistry {
    pub robots: BTreeMap<String, Robot>,
}

impl RobotRegistry {
    /// Loads every `*.toml` in `dir`; the first broken robot is an error (fail at start-up,
    /// not at the first command).
    pub fn load(dir: &Path) -> Result<Self, RobotError> {
        let mut robots = BTreeMap::new();
        for name in config_names(dir)? {
            robots.insert(name.clone(), Robot::load(dir, &name)?);
        }
        Ok(Self { robots })
    }

    pub fn get(&self, name: &str) -> Option<&Robot> {
        self.robots.get(name)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("robots")
    }

    #[test]
    fn the_shipped_robots_load() {
        let r = RobotRegistry::load(&dir()).unwrap();
        let ur = r.get("ur5e").unwrap();
        assert_eq!(ur.mapped.iter().filter(|m| m.is_some()).count(), 5);
        let so = r.get("so101").unwrap();
        assert_eq!(so.model.dof(), 6, "five arm joints and the gripper");
        assert!(so.mapped.iter().all(|m| m.is_some()));
        assert_eq!(
            so.ik_model.as_ref().unwrap().dof(),
            5,
            "the IK leaves the gripper out"
        );
        assert!(r.get("nope").is_none());
    }

    #[test]
    fn a_mapping_to_an_unknown_joint_is_refused_at_load() {
        let tmp = std::env::temp_dir().join(format!("pb-robots-{}", std::process::id()));
        std::fs::create_dir_all(&tmp).unwrap();
        std::fs::copy(dir().join("ur5e.urdf"), tmp.join("ur5e.urdf")).unwrap();
        let text = std::fs::read_to_string(dir().join("ur5e.toml"))
            .unwrap()
            .replace("elbow_joint", "elbow_jiont");
        std::fs::write(tmp.join("bad.toml"), text).unwrap();
        let err = Robot::load(&tmp, "bad").unwrap_err();
        assert!(err.to_string().contains("elbow_jiont"), "{err}");
        std::fs::remove_dir_all(&tmp).unwrap();
    }
}
