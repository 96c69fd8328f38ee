//! Two-bone IK for one arm.
//!
//! With the shoulder S, the wrist W and the bone lengths L₁ (upper arm) and L₂ (forearm)
//! known, the elbow lies on a circle: centre C = S + a·u with u = (W−S)/d, d = |W−S|,
//! a = (L₁² − L₂² + d²) / 2d, radius r = √(L₁² − a²), in the plane perpendicular to u.
//! Where on the circle (the swivel) comes from a hint point: the elbow is the circle
//! point nearest the hint. A wrist further than L₁+L₂ (or nearer than |L₁−L₂|) cannot be
//! reached: it is clamped onto the reachable shell along S→W and the solution flagged.

use super::bones::ArmBones;
use super::Point;

/// An elbow (and possibly clamped wrist) that satisfy the bone lengths exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmSolution {
    pub elbow: Point,
    /// The wrist used: the input, or its clamp onto the reachable shell.
    pub wrist: Point,
    /// False when the wrist had to be clamped.
    pub reachable: bool,
}

/// Any unit vector perpendicular to `u` (a unit vector), preferring image-down.
fn perpendicular(u: &Point) -> Point {
    for axis in [Point::y(), Point::x(), Point::z()] {
        let v = axis - u * axis.dot(u);
        if v.norm() > 1e-3 {
            return v.normalize();
        }
    }
    Point::y()
}

/// The circle the elbow lies on for a reachable wrist.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Circle {
    pub centre: Point,
    pub radius: f32,
    /// Unit vector from the shoulder to the wrist (the circle's normal).
    pub axis: Point,
}

/// The elbow's circle, or for an unreachable wrist the single point of the straight (or
/// folded) arm toward it, with radius 0: where the elbow is when nothing says where on
/// the circle (the swivel) it is, and how far from it the elbow can be (`radius`).
/// `None` for non-finite inputs, implausible bones, or a wrist on the shoulder.
///
/// ```
/// use posebridge::ik::{bones::ArmBones, geometric::circle, Point};
/// let bones = ArmBones { upper_arm: 0.3, forearm: 0.3 };
/// let c = circle(&Point::zeros(), &Point::new(0.3, 0.0, 0.0), &bones).unwrap();
/// assert!((c.centre - Point::new(0.15, 0.0, 0.0)).norm() < 1e-6);
/// assert!((c.radius - (0.3f32.powi(2) - 0.15f32.powi(2)).sqrt()).abs() < 1e-6);
/// // Out of reach: the straight arm, radius 0.
/// let far = circle(&Point::zeros(), &Point::new(0.9, 0.0, 0.0), &bones).unwrap();
/// assert!((far.centre - Point::new(0.3, 0.0, 0.0)).norm() < 1e-6 && far.radius == 0.0);
/// assert!(circle(&Point::zeros(), &Point::zeros(), &bones).is_none());
/// ```
pub fn circle(shoulder: &Point, wrist: &Point, bones: &ArmBones) -> Option<Circle> {
    let finite = |p: &Point| p.iter().all(|v| v.is_finite());
    if !(finite(shoulder) && finite(wrist) && bones.is_plausible()) {
        return None;
    }
    let (l1, l2) = (bones.upper_arm, bones.forearm);
    let to_wrist = wrist - shoulder;
    let d = to_wrist.norm();
    if d <= 1e-6 {
        return None;
    }
    let axis = to_wrist / d;
    if d > l1 + l2 || d < (l1 - l2).abs() {
        let sign = if d > l1 + l2 || l1 >= l2 { 1.0 } else { -1.0 };
        return Some(Circle {
            centre: shoulder + axis * (sign * l1),
            radius: 0.0,
            axis,
        });
    }
    let a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d);
    Some(Circle {
        centre: shoulder + axis * a,
        radius: (l1 * l1 - a * a).max(0.0).sqrt(),
        axis,
    })
}

/// Solves the elbow for a shoulder, a wrist, bone lengths and a swivel hint. `None` when
/// any input is non-finite or the bones are not plausible.
///
/// ```
/// use posebridge::ik::{bones::ArmBones, geometric::solve_elbow, Point};
/// let bones = ArmBones { upper_arm: 0.3, forearm: 0.3 };
/// let s = Point::zeros();
/// // Straight arm: exactly at the reach limit, still reachable.
/// let w = Point::new(0.6, 0.0, 0.0);
/// let sol = solve_elbow(&s, &w, &bones, &Point::new(0.3, 1.0, 0.0)).unwrap();
/// assert!(sol.reachable && (sol.elbow - Point::new(0.3, 0.0, 0.0)).norm() < 1e-5);
/// // Beyond the limit: clamped and flagged.
/// let far = solve_elbow(&s, &Point::new(0.9, 0.0, 0.0), &bones, &Point::y()).unwrap();
/// assert!(!far.reachable && (far.wrist - w).norm() < 1e-5);
/// assert!(solve_elbow(&s, &Point::new(f32::NAN, 0.0, 0.0), &bones, &Point::y()).is_none());
/// ```
pub fn solve_elbow(
    shoulder: &Point,
    wrist: &Point,
    bones: &ArmBones,
    hint: &Point,
) -> Option<ArmSolution> {
    let finite = |p: &Point| p.iter().all(|v| v.is_finite());
    if !(finite(shoulder) && finite(wrist) && finite(hint) && bones.is_plausible()) {
        return None;
    }
    let (l1, l2) = (bones.upper_arm, bones.forearm);
    let to_wrist = wrist - shoulder;
    let d = to_wrist.norm();
    let u = if d > 1e-6 {
        to_wrist / d
    } else {
        // Wrist on the shoulder: any direction; take the hint's.
        let h = hint - shoulder;
        if h.norm() > 1e-6 {
            h.normalize()
        } else {
            Point::y()
        }
    };
    let (reach_max, reach_min) = (l1 + l2, (l1 - l2).abs());
    if d > reach_max || d < reach_min {
        // Clamp onto the shell; the arm is then straight (far) or folded (near).
        let clamped_d = d.clamp(reach_min, reach_max);
        let wrist = shoulder + u * clamped_d;
        let elbow = if d > reach_max || l1 >= l2 {
            shoulder + u * l1
        } else {
            shoulder - u * l1
        };
        return Some(ArmSolution {
            elbow,
            wrist,
            reachable: false,
        });
    }
    let a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d.max(1e-6));
    let r = (l1 * l1 - a * a).max(0.0).sqrt();
    let centre = shoulder + u * a;
    let off = hint - centre;
    let v = off - u * off.dot(&u);
    let dir = if v.norm() > 1e-6 {
        v.normalize()
    } else {
        perpendicular(&u)
    };
    Some(ArmSolution {
        elbow: centre + dir * r,
        wrist: *wrist,
        reachable: true,
    })
}

/// The wrist from a visible elbow when the wrist is occluded: one forearm length along
/// `direction` (the last confident forearm direction, or the upper arm's). `None` for a
/// zero or non-finite direction.
///
/// ```
/// use posebridge::ik::{geometric::extend_forearm, Point};
/// let w = extend_forearm(&Point::new(0.3, 0.0, 0.0), &Point::new(0.0, 2.0, 0.0), 0.25).unwrap();
/// assert!((w - Point::new(0.3, 0.25, 0.0)).norm() < 1e-6);
/// assert!(extend_forearm(&Point::zeros(), &Point::zeros(), 0.25).is_none());
/// ```
pub fn extend_forearm(elbow: &Point, direction: &Point, forearm: f32) -> Option<Point> {
    let n = direction.norm();
    (n.is_finite() && n > 1e-6 && elbow.iter().all(|v| v.is_finite()))
        .then(|| elbow + direction / n * forearm)
}

#[cfg(test)]
mod tests {
    use super::*;

    const BONES: ArmBones = ArmBones {
        upper_arm: 0.30,
        forearm: 0.25,
    };

    fn check_lengths(s: &Point, sol: &ArmSolution) {
        assert!(((sol.elbow - s).norm() - BONES.upper_arm).abs() < 1e-5);
        assert!(((sol.wrist - sol.elbow).norm() - BONES.forearm).abs() < 1e-5);
    }

    #[test]
    fn recovers_the_true_elbow_from_a_nearby_hint() {
        let s = Point::new(0.2, -0.5, 0.0);
        // A bent arm: elbow down and forward, wrist forward.
        let e = s + Point::new(0.05, 0.28, -0.09).normalize() * BONES.upper_arm;
        let w = e + Point::new(0.1, -0.2, -0.9).normalize() * BONES.forearm;
        let hint = e + Point::new(0.03, 0.02, 0.0); // a noisy, low-confidence detection
        let sol = solve_elbow(&s, &w, &BONES, &hint).unwrap();
        assert!(sol.reachable);
        check_lengths(&s, &sol);
        // The nearest circle point is closer to the truth than the noisy detection was
        // (and, by the triangle inequality, never more than twice as far).
        let (err, noise) = ((sol.elbow - e).norm(), (hint - e).norm());
        assert!(err < noise, "error {err} m from a hint {noise} m off");
    }

    #[test]
    fn too_near_a_wrist_folds_the_arm() {
        let s = Point::zeros();
        let sol = solve_elbow(&s, &Point::new(0.01, 0.0, 0.0), &BONES, &Point::y()).unwrap();
        assert!(!sol.reachable);
        check_lengths(&s, &sol);
        assert!(
            ((sol.wrist - s).norm() - 0.05).abs() < 1e-5,
            "clamped to |L1-L2|"
        );
    }

    #[test]
    fn a_hint_on_the_axis_still_gives_a_valid_elbow() {
        let s = Point::zeros();
        let w = Point::new(0.0, 0.4, 0.0);
        let sol = solve_elbow(&s, &w, &BONES, &Point::new(0.0, 0.2, 0.0)).unwrap();
        check_lengths(&s, &sol);
    }
}
