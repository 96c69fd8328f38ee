//! A robot hand's configuration, its governor and its governed commands.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::model::{HandModel, V};
use super::optimiser::{
    direct_angles, hand_scale, human_targets, in_palm, optimise, palm_frame, OptimiserOptions,
};
use crate::pose::topology::Side;
use crate::robot::model::RobotError;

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
            crate::robot::registry::read_config(dir, name, |c: &HandConfig| &c.urdf)?;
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
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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
) -> crate::robot::retarget::Command {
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
    crate::robot::retarget::assemble(&hand.name, names, out, &[])
}

/// Every robot hand in `dir` (`robots/hands/`), by name; a missing directory is none.
pub fn load_hands(dir: &Path) -> Result<std::collections::BTreeMap<String, RobotHand>, RobotError> {
    let mut out = std::collections::BTreeMap::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    for name in crate::robot::registry::config_names(dir)? {
        out.insert(name.clone(), RobotHand::load(dir, &name)?);
    }
    Ok(out)
}
