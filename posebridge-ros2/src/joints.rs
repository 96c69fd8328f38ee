//! Joint names between posebridge's robot and the ROS 2 controller's, and the reading of
//! a `sensor_msgs/JointState` into posebridge's joint order. A state that does not name
//! every joint is refused with the names on both sides: a guessed mapping would drive the
//! wrong joint.

use std::collections::HashMap;

use thiserror::Error;

use crate::msgs::JointState;

/// What is wrong with a joint mapping or a joint state.
#[derive(Debug, Error, PartialEq)]
pub enum JointError {
    /// A `--joint-map` entry that is not `ours=theirs`.
    #[error("--joint-map entry {entry:?} is not ours=theirs")]
    MapSyntax {
        /// The entry as given.
        entry: String,
    },
    /// A `--joint-map` entry naming a joint the robot does not have.
    #[error(
        "--joint-map names {joint:?}, which robot {robot} does not have (its joints: {ours:?})"
    )]
    MapUnknownJoint {
        /// The unknown name.
        joint: String,
        /// posebridge's robot.
        robot: String,
        /// Its joints.
        ours: Vec<String>,
    },
    /// Two of our joints mapped to one controller joint, or one joint mapped twice.
    #[error("--joint-map maps {name:?} twice")]
    MapDuplicate {
        /// The repeated name.
        name: String,
    },
    /// The joint state lacks some of the robot's joints (after mapping).
    #[error("joint state lacks {missing:?} (expected {expected:?}, the state names {received:?}; map names with --joint-map ours=theirs)")]
    Mismatch {
        /// Controller names not in the state.
        missing: Vec<String>,
        /// Every controller name the bridge needs.
        expected: Vec<String>,
        /// The names the state carries.
        received: Vec<String>,
    },
    /// An array whose length is not the number of names.
    #[error("joint state has {len} {field} values for {names} names")]
    Length {
        /// `position` or `velocity`.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The number of names.
        names: usize,
    },
    /// A state without velocities, which the governor anchors on.
    #[error("joint state has no velocity (the governor anchors on it); run with --assume-zero-velocity only if the robot is known to be at rest whenever it reports")]
    NoVelocity,
    /// NaN or infinity.
    #[error("joint state {field} of {joint:?} is not finite")]
    NonFinite {
        /// `position` or `velocity`.
        field: &'static str,
        /// The controller's joint name.
        joint: String,
    },
}

/// Parses `--joint-map ours=theirs,...` (an empty string: no renames).
pub fn parse_map(spec: &str) -> Result<Vec<(String, String)>, JointError> {
    spec.split(',')
        .map(str::trim)
        .filter(|e| !e.is_empty())
        .map(|entry| match entry.split_once('=') {
            Some((ours, theirs)) if !ours.trim().is_empty() && !theirs.trim().is_empty() => {
                Ok((ours.trim().to_string(), theirs.trim().to_string()))
            }
            _ => Err(JointError::MapSyntax {
                entry: entry.to_string(),
            }),
        })
        .collect()
}

/// A measured state in posebridge's joint order.
#[derive(Debug, Clone, PartialEq)]
pub struct Measured {
    /// Positions, posebridge's order.
    pub positions: Vec<f64>,
    /// Velocities, posebridge's order.
    pub velocities: Vec<f64>,
}

/// posebridge's joint order and each joint's name on the controller's side.
#[derive(Debug, Clone)]
pub struct JointMap {
    ours: Vec<String>,
    theirs: Vec<String>,
}

impl JointMap {
    /// The controller's names for `ours` (robot `robot`): renamed by `renames`, else
    /// the same.
    pub fn new(
        robot: &str,
        ours: Vec<String>,
        renames: &[(String, String)],
    ) -> Result<Self, JointError> {
        let mut table: HashMap<&str, &str> = HashMap::new();
        for (o, t) in renames {
            if !ours.contains(o) {
                return Err(JointError::MapUnknownJoint {
                    joint: o.clone(),
                    robot: robot.to_string(),
                    ours: ours.clone(),
                });
            }
            if table.insert(o, t).is_some() {
                return Err(JointError::MapDuplicate { name: o.clone() });
            }
        }
        let theirs: Vec<String> = ours
            .iter()
            .map(|o| table.get(o.as_str()).map_or(o.clone(), |t| t.to_string()))
            .collect();
        for (i, t) in theirs.iter().enumerate() {
            if theirs[..i].contains(t) {
                return Err(JointError::MapDuplicate { name: t.clone() });
            }
        }
        Ok(JointMap { ours, theirs })
    }

    /// posebridge's joint names, its order.
    pub fn ours(&self) -> &[String] {
        &self.ours
    }

    /// The controller's joint names, posebridge's order (a trajectory's `joint_names`).
    pub fn theirs(&self) -> &[String] {
        &self.theirs
    }

    /// Reads `state` into posebridge's order. Extra joints in the state (a gripper the
    /// bridge does not drive) are ignored; a missing one is an error naming both sides.
    /// Without velocities, `assume_zero_velocity` decides between zeros and an error.
    pub fn measured(
        &self,
        state: &JointState,
        assume_zero_velocity: bool,
    ) -> Result<Measured, JointError> {
        let n = state.name.len();
        if state.position.len() != n {
            return Err(JointError::Length {
                field: "position",
                len: state.position.len(),
                names: n,
            });
        }
        let has_velocity = !state.velocity.is_empty();
        if has_velocity && state.velocity.len() != n {
            return Err(JointError::Length {
                field: "velocity",
                len: state.velocity.len(),
                names: n,
            });
        }
        if !has_velocity && !assume_zero_velocity {
            return Err(JointError::NoVelocity);
        }
        let index: HashMap<&str, usize> = state
            .name
            .iter()
            .enumerate()
            .map(|(i, s)| (s.as_str(), i))
            .collect();
        let missing: Vec<String> = self
            .theirs
            .iter()
            .filter(|t| !index.contains_key(t.as_str()))
            .cloned()
            .collect();
        if !missing.is_empty() {
            return Err(JointError::Mismatch {
                missing,
                expected: self.theirs.clone(),
                received: state.name.clone(),
            });
        }
        let mut positions = Vec::with_capacity(self.theirs.len());
        let mut velocities = Vec::with_capacity(self.theirs.len());
        for t in &self.theirs {
            let i = index[t.as_str()];
            let (p, v) = (
                state.position[i],
                if has_velocity { state.velocity[i] } else { 0.0 },
            );
            for (field, x) in [("position", p), ("velocity", v)] {
                if !x.is_finite() {
                    return Err(JointError::NonFinite {
                        field,
                        joint: t.clone(),
                    });
                }
            }
            positions.push(p);
            velocities.push(v);
        }
        Ok(Measured {
            positions,
            velocities,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    fn state(n: &[&str], p: &[f64], v: &[f64]) -> JointState {
        JointState {
            name: names(n),
            position: p.to_vec(),
            velocity: v.to_vec(),
            ..Default::default()
        }
    }

    #[test]
    fn renames_and_reorders() {
        let renames = parse_map("a=arm_a, b=arm_b").unwrap();
        let map = JointMap::new("r", names(&["a", "b", "c"]), &renames).unwrap();
        assert_eq!(map.theirs(), names(&["arm_a", "arm_b", "c"]).as_slice());
        let s = state(
            &["c", "gripper", "arm_b", "arm_a"],
            &[3.0, 9.0, 2.0, 1.0],
            &[0.3, 0.9, 0.2, 0.1],
        );
        let m = map.measured(&s, false).unwrap();
        assert_eq!(m.positions, vec![1.0, 2.0, 3.0]);
        assert_eq!(m.velocities, vec![0.1, 0.2, 0.3]);
    }

    #[test]
    fn a_missing_joint_is_refused_naming_both_sides() {
        let map = JointMap::new("r", names(&["a", "b"]), &[]).unwrap();
        let err = map.measured(&state(&["a", "x"], &[0.0, 0.0], &[]), true);
        assert_eq!(
            err,
            Err(JointError::Mismatch {
                missing: names(&["b"]),
                expected: names(&["a", "b"]),
                received: names(&["a", "x"]),
            })
        );
        let text = err.unwrap_err().to_string();
        assert!(text.contains("\"b\"") && text.contains("\"x\""), "{text}");
    }

    #[test]
    fn velocities_are_required_unless_assumed_zero() {
        let map = JointMap::new("r", names(&["a"]), &[]).unwrap();
        let s = state(&["a"], &[0.5], &[]);
        assert_eq!(map.measured(&s, false), Err(JointError::NoVelocity));
        assert_eq!(map.measured(&s, true).unwrap().velocities, vec![0.0]);
    }

    #[test]
    fn bad_states_and_maps_are_refused() {
        let map = JointMap::new("r", names(&["a"]), &[]).unwrap();
        assert!(matches!(
            map.measured(&state(&["a"], &[], &[]), true),
            Err(JointError::Length {
                field: "position",
                ..
            })
        ));
        assert!(matches!(
            map.measured(&state(&["a"], &[f64::NAN], &[0.0]), false),
            Err(JointError::NonFinite {
                field: "position",
                ..
            })
        ));
        assert!(matches!(
            parse_map("a=b,c"),
            Err(JointError::MapSyntax { .. })
        ));
        assert!(matches!(
            JointMap::new("r", names(&["a"]), &parse_map("z=y").unwrap()),
            Err(JointError::MapUnknownJoint { .. })
        ));
        assert!(matches!(
            JointMap::new("r", names(&["a", "b"]), &parse_map("a=b").unwrap()),
            Err(JointError::MapDuplicate { .. })
        ));
    }
}
