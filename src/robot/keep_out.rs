//! Keep-out zones (robot TOML `keep_out`): planes and boxes the tool and the elbow stay
//! out of, checked by forward kinematics on every command before it is sent.

use nalgebra::Vector3;

use super::kinematics::frames;
use super::registry::{KeepOut, Robot};
use crate::safety::envelope::rest_position;
use crate::safety::governor::{Governed, Governor};

/// Kept between the zones and the checked points (m): DESIGN.md's "decelerate within
/// 1–2 cm".
pub const CLEARANCE: f64 = 0.02;

/// The points checked: the elbow (the third joint's origin, when there is one) and the
/// tool (the chain's tip).
pub fn checked_points(robot: &Robot, q: &[f64]) -> Vec<Vector3<f64>> {
    match frames(&robot.model, q) {
        Ok((joints, tip)) => {
            let mut out = vec![tip.translation.vector];
            if let Some(elbow) = joints.get(2) {
                out.push(elbow.translation.vector);
            }
            out
        }
        Err(_) => Vec::new(),
    }
}

/// How far `p` is outside `zone` (m; negative inside).
///
/// ```
/// use posebridge::robot::keep_out::clearance;
/// use posebridge::robot::registry::KeepOut;
/// use nalgebra::Vector3;
/// let table = KeepOut::Plane { normal: [0.0, 0.0, 2.0], offset: 0.0 };
/// assert!((clearance(&table, &Vector3::new(1.0, 1.0, 0.3)) - 0.3).abs() < 1e-12);
/// let wall = KeepOut::Box { min: [0.0, 0.0, 0.0], max: [1.0, 1.0, 1.0] };
/// assert!((clearance(&wall, &Vector3::new(1.5, 0.5, 0.5)) - 0.5).abs() < 1e-12);
/// assert!((clearance(&wall, &Vector3::new(0.9, 0.5, 0.5)) + 0.1).abs() < 1e-12);
/// ```
pub fn clearance(zone: &KeepOut, p: &Vector3<f64>) -> f64 {
    match zone {
        KeepOut::Plane { normal, offset } => {
            let n = Vector3::from(*normal);
            let len = n.norm();
            (n.dot(p) - offset) / len
        }
        KeepOut::Box { min, max } => {
            let (lo, hi) = (Vector3::from(*min), Vector3::from(*max));
            let outside = (lo - p).sup(&(p - hi)).sup(&Vector3::zeros());
            if outside.norm() > 0.0 {
                outside.norm()
            } else {
                // Inside: minus the distance to the nearest face.
                -(p - lo).inf(&(hi - p)).min()
            }
        }
    }
}

/// Whether configuration `q` keeps every checked point `CLEARANCE` from every zone.
pub fn clear(robot: &Robot, q: &[f64]) -> bool {
    let points = checked_points(robot, q);
    robot
        .config
        .keep_out
        .iter()
        .all(|z| points.iter().all(|p| clearance(z, p) >= CLEARANCE))
}

/// Governs one step towards `targets`, unless the command, or where braking from it would
/// bring the arm to rest, would put the tool or elbow in a keep-out zone: then every joint
/// holds (decelerating; the last sent state's own rest configuration was clear). Returns
/// the step and whether the zones held it.
pub fn governed_step(
    robot: &Robot,
    governor: &mut Governor,
    targets: &[f64],
    confident: &[bool],
    dt: f64,
) -> (Governed, bool) {
    governed(robot, governor, dt, |g| g.step(targets, confident, dt))
}

/// [`governed_step`] for any step of the governor (`step` runs on a trial copy first).
pub fn governed(
    robot: &Robot,
    governor: &mut Governor,
    dt: f64,
    step: impl Fn(&mut Governor) -> Governed,
) -> (Governed, bool) {
    if robot.config.keep_out.is_empty() {
        return (step(governor), false);
    }
    let mut trial = governor.clone();
    let out = step(&mut trial);
    let rest: Vec<f64> = trial
        .limits()
        .iter()
        .zip(&out.state.positions)
        .zip(out.state.velocities.iter().zip(trial.accelerations()))
        .map(|((l, &p), (&v, &a))| {
            rest_position(p, v, a, l.acceleration, l.jerk).clamp(l.lower, l.upper)
        })
        .collect();
    // Already inside (started there): motion that does not go deeper is allowed.
    let before_clear = clear(robot, &governor.state().positions);
    if (clear(robot, &out.state.positions) && clear(robot, &rest)) || !before_clear {
        *governor = trial;
        return (out, false);
    }
    (governor.hold(dt), true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::kinematics::forward;
    use crate::robot::registry::RobotRegistry;
    use crate::robot::retarget::{governor, home};

    #[test]
    fn the_tool_stops_at_a_table_and_holds_there() {
        let reg =
            RobotRegistry::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots"))
                .unwrap();
        let mut robot = reg.get("ur5e").unwrap().clone();
        let start = home(&robot);
        let tool_z = forward(&robot.model, &start.positions)
            .unwrap()
            .translation
            .z;
        // A table 15 cm below the tool; the target swings the arm down through it.
        let table = tool_z - 0.15;
        robot.config.keep_out = vec![KeepOut::Plane {
            normal: [0.0, 0.0, 1.0],
            offset: table,
        }];
        let mut g = governor(&robot, &start, 1.0);
        let mut target = start.positions.clone();
        target[1] += 1.2;
        let mut flagged = 0;
        let mut lowest = f64::INFINITY;
        for _ in 0..400 {
            let (out, held) = governed_step(&robot, &mut g, &target, &[true; 6], 0.01);
            flagged += held as usize;
            for p in checked_points(&robot, &out.state.positions) {
                lowest = lowest.min(p.z - table);
            }
        }
        assert!(flagged > 0, "the zone held the arm");
        assert!(lowest >= 0.0, "entered the table by {:.4} m", -lowest);
        assert!(
            lowest < 0.06,
            "stopped {lowest:.3} m above it: near the boundary"
        );
        assert!(g.state().velocities.iter().all(|v| *v == 0.0), "at rest");
    }
}
