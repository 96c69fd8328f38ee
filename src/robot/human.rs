//! Human arm angles from 3D keypoints, in a torso frame.
//!
//! **Torso frame.** x: from the right shoulder to the left (the person's left); y: down the
//! trunk (mid-shoulder → mid-hip, made perpendicular to x); z = x × y, backward. Forward
//! is −z. Right arms are mirrored (x → −x) and use the left arm's formulas, so every angle
//! means the same on both sides.
//!
//! **Angles** (radians), with u the upper-arm direction and f the forearm direction in the
//! torso frame, and ⊥ meaning "not defined there":
//! - flexion φ: forward elevation; u = (sin α, cos α cos φ, −cos α sin φ); 0 hanging, π/2
//!   forward, π overhead, negative for extension.
//! - abduction α: elevation out of the sagittal plane, towards the side; ±π/2 is ⊥ for φ.
//! - elbow flexion θ: the angle between u and f; 0 straight; ⊥ for ρ at θ = 0.
//! - internal rotation ρ: the forearm plane turned about the upper arm. With the arm frame
//!   R = Rx(−φ)·Rz(−α), f = R·Ry(ρ)·(0, cos θ, −sin θ); 0 with the forearm pointing forward
//!   when the arm hangs, positive turning the hand towards the body.
//!
//! **Wrist angles**, where the hand's index and pinky knuckles are known (BlazePose's own
//! `*_index`/`*_pinky`, or a hand model's MCPs). The forearm frame is G = R·Ry(ρ)·Rx(−θ)
//! (its y axis is the forearm); in it the neutral hand continues the forearm with the palm
//! facing −x (towards the body when the forearm points forward) and the thumb towards −z.
//! The hand frame is H = G·Ry(π)·Rz(β)·Rx(−γ):
//! - pronation π: the palm turned about the forearm; positive turns the palm down when the
//!   forearm points forward; ⊥ at θ = 0 (like ρ) and at β = ±π/2.
//! - wrist flexion β: the hand bent towards the palm (palmar flexion), negative for extension.
//! - deviation γ: the hand bent towards the thumb (radial), negative towards the pinky.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// Which arm.
pub use crate::pose::topology::Side;

type V = Vector3<f64>;

/// Shoulder, elbow, wrist of one arm and the torso landmarks, world coordinates.
#[derive(Clone, Copy, Debug)]
pub struct ArmKeypoints {
    pub side: Side,
    pub left_shoulder: V,
    pub right_shoulder: V,
    pub left_hip: V,
    pub right_hip: V,
    pub shoulder: V,
    pub elbow: V,
    pub wrist: V,
}

/// The angles of one arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmAngles {
    pub flexion: f64,
    pub abduction: f64,
    pub internal_rotation: f64,
    pub elbow_flexion: f64,
}

/// Below this definedness an angle's joints freeze ([`ArmAngles::flexion_definedness`]):
/// sin 10°, i.e. abduction past 80° or an elbow within 10° of straight.
pub const SINGULAR_ENTER: f64 = 0.17;
/// Above this definedness frozen joints follow again (sin 15°): the gap is the hysteresis
/// that keeps noise at the threshold from toggling them.
pub const SINGULAR_EXIT: f64 = 0.26;

impl ArmAngles {
    /// How well flexion is defined, in [0, 1]: the length of the vector its atan2 reads,
    /// cos α (0 with the arm straight out to the side, where any flexion fits).
    ///
    /// ```
    /// use posebridge::robot::human::ArmAngles;
    /// let a = |abduction: f64| ArmAngles { flexion: 0.0, abduction, internal_rotation: 0.0, elbow_flexion: 1.0 };
    /// assert_eq!(a(0.0).flexion_definedness(), 1.0);
    /// assert!(a(89f64.to_radians()).flexion_definedness() < 0.02);
    /// ```
    pub fn flexion_definedness(&self) -> f64 {
        self.abduction.cos().abs()
    }

    /// How well internal rotation (and so every wrist angle, measured in the forearm's
    /// frame) is defined: it needs flexion, and a bent elbow (sin θ; 0 when straight or
    /// fully folded).
    ///
    /// ```
    /// use posebridge::robot::human::ArmAngles;
    /// let a = |elbow_flexion: f64| ArmAngles { flexion: 0.5, abduction: 0.2, internal_rotation: 0.0, elbow_flexion };
    /// assert!(a(0.02).rotation_definedness() < 0.03);
    /// assert!(a(1.5).rotation_definedness() > 0.9);
    /// ```
    pub fn rotation_definedness(&self) -> f64 {
        self.flexion_definedness()
            .min(self.elbow_flexion.sin().abs())
    }
}

/// The wrist's angles (radians), conventions in the module docs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WristAngles {
    pub flexion: f64,
    pub deviation: f64,
    pub pronation: f64,
}

impl WristAngles {
    /// How well pronation is defined beyond the forearm's frame: cos β (the palm's normal
    /// is read about the forearm, which a hand bent 90° lines up with).
    pub fn pronation_definedness(&self) -> f64 {
        self.flexion.cos().abs()
    }
}

/// The hand's index and pinky knuckles, world coordinates.
#[derive(Clone, Copy, Debug)]
pub struct HandKeypoints {
    pub index: V,
    pub pinky: V,
}

/// The torso frame's axes as the columns of a rotation (world ← torso); `None` when the
/// shoulders coincide or the trunk is parallel to them.
pub fn torso_frame(
    left_shoulder: &V,
    right_shoulder: &V,
    left_hip: &V,
    right_hip: &V,
) -> Option<Matrix3<f64>> {
    let x = (left_shoulder - right_shoulder).try_normalize(1e-9)?;
    let down = (left_hip + right_hip) / 2.0 - (left_shoulder + right_shoulder) / 2.0;
    let y = (down - x * down.dot(&x)).try_normalize(1e-9)?;
    Some(Matrix3::from_columns(&[x, y, x.cross(&y)]))
}

/// The arm frame for flexion φ and abduction α (its y axis is the upper arm).
fn arm_frame(flexion: f64, abduction: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&V::x_axis(), -flexion)
        * Rotation3::from_axis_angle(&V::z_axis(), -abduction)
}

/// The forearm frame G for given arm angles (its y axis is the forearm).
fn forearm_frame(a: &ArmAngles) -> Rotation3<f64> {
    arm_frame(a.flexion, a.abduction)
        * Rotation3::from_axis_angle(&V::y_axis(), a.internal_rotation)
        * Rotation3::from_axis_angle(&V::x_axis(), -a.elbow_flexion)
}

/// World → the (mirrored) torso coordinates both arms share.
fn torso_coordinates(k: &ArmKeypoints) -> Option<impl Fn(V) -> V> {
    let frame = torso_frame(
        &k.left_shoulder,
        &k.right_shoulder,
        &k.left_hip,
        &k.right_hip,
    )?;
    let mirror = match k.side {
        Side::Left => V::new(1.0, 1.0, 1.0),
        Side::Right => V::new(-1.0, 1.0, 1.0),
    };
    Some(move |v: V| (frame.transpose() * v).component_mul(&mirror))
}

/// The wrist's angles given the arm's; `None` for degenerate input (coincident knuckles,
/// a hand folded onto the forearm's axis).
///
/// ```
/// use posebridge::robot::human::*;
/// use nalgebra::Rotation3;
/// let arm = ArmAngles { flexion: 0.0, abduction: 0.0, internal_rotation: 0.0, elbow_flexion: 1.2 };
/// let wrist = WristAngles { flexion: 0.4, deviation: -0.2, pronation: 0.7 };
/// let (k, hand) = synthesize_hand(Side::Right, &arm, &wrist, &Rotation3::identity());
/// let got = wrist_angles(&k, &arm, &hand).unwrap();
/// assert!((got.flexion - 0.4).abs() < 1e-9 && (got.pronation - 0.7).abs() < 1e-9);
/// ```
pub fn wrist_angles(
    k: &ArmKeypoints,
    arm: &ArmAngles,
    hand: &HandKeypoints,
) -> Option<WristAngles> {
    let to_torso = torso_coordinates(k)?;
    let g = forearm_frame(arm).inverse();
    let (i, p) = (
        g * to_torso(hand.index - k.wrist),
        g * to_torso(hand.pinky - k.wrist),
    );
    let h = (i + p).try_normalize(1e-9)?;
    // The palm normal: pinky × index points out of the palm (−x at neutral).
    let n = p.cross(&i).try_normalize(1e-9)?;
    let pronation = n.z.atan2(-n.x);
    let h = Rotation3::from_axis_angle(&V::y_axis(), -pronation) * h;
    Some(WristAngles {
        flexion: (-h.x).atan2(h.y),
        deviation: (-h.z).clamp(-1.0, 1.0).asin(),
        pronation,
    })
}

/// The arm's angles; `None` for degenerate input (coincident joints, no torso frame).
pub fn arm_angles(k: &ArmKeypoints) -> Option<ArmAngles> {
    let to_torso = torso_coordinates(k)?;
    let u = to_torso(k.elbow - k.shoulder).try_normalize(1e-9)?;
    let f = to_torso(k.wrist - k.elbow).try_normalize(1e-9)?;
    let abduction = u.x.clamp(-1.0, 1.0).asin();
    let flexion = (-u.z).atan2(u.y);
    let elbow_flexion = u.dot(&f).clamp(-1.0, 1.0).acos();
    let local = arm_frame(flexion, abduction).inverse() * f;
    let internal_rotation = (-local.x).atan2(-local.z);
    Some(ArmAngles {
        flexion,
        abduction,
        internal_rotation,
        elbow_flexion,
    })
}

/// Keypoints for given angles (the inverse of [`arm_angles`]), for tests and tools: a
/// torso at `torso` (world ← torso rotation), shoulders `width` apart, bones as given.
pub fn synthesize(
    side: Side,
    a: &ArmAngles,
    torso: &Rotation3<f64>,
    width: f64,
    upper: f64,
    fore: f64,
) -> ArmKeypoints {
    let sign = match side {
        Side::Left => 1.0,
        Side::Right => -1.0,
    };
    let r = arm_frame(a.flexion, a.abduction);
    let u = r * V::y();
    let f = r
        * Rotation3::from_axis_angle(&V::y_axis(), a.internal_rotation)
        * V::new(0.0, a.elbow_flexion.cos(), -a.elbow_flexion.sin());
    let mirror = V::new(sign, 1.0, 1.0);
    let world = |v: V| torso * v.component_mul(&mirror);
    let (ls, rs) = (
        torso * V::new(width / 2.0, -0.5, 0.0),
        torso * V::new(-width / 2.0, -0.5, 0.0),
    );
    let shoulder = if sign > 0.0 { ls } else { rs };
    let elbow = shoulder + world(u) * upper;
    ArmKeypoints {
        side,
        left_shoulder: ls,
        right_shoulder: rs,
        left_hip: torso * V::new(0.1, 0.0, 0.0),
        right_hip: torso * V::new(-0.1, 0.0, 0.0),
        shoulder,
        elbow,
        wrist: elbow + world(f) * fore,
    }
}

/// A standard arm (shoulders 0.4 m apart, bones 0.3 and 0.25 m) with a hand (knuckles
/// 0.09 m past the wrist, 0.04 m apart) at the given angles, for tests and tools.
pub fn synthesize_hand(
    side: Side,
    arm: &ArmAngles,
    wrist: &WristAngles,
    torso: &Rotation3<f64>,
) -> (ArmKeypoints, HandKeypoints) {
    let k = synthesize(side, arm, torso, 0.4, 0.3, 0.25);
    let h = forearm_frame(arm)
        * Rotation3::from_axis_angle(&V::y_axis(), wrist.pronation)
        * Rotation3::from_axis_angle(&V::z_axis(), wrist.flexion)
        * Rotation3::from_axis_angle(&V::x_axis(), -wrist.deviation);
    let sign = match side {
        Side::Left => 1.0,
        Side::Right => -1.0,
    };
    let world = |v: V| k.wrist + torso * (h * v).component_mul(&V::new(sign, 1.0, 1.0));
    let hand = HandKeypoints {
        index: world(V::new(0.0, 0.09, -0.02)),
        pinky: world(V::new(0.0, 0.09, 0.02)),
    };
    (k, hand)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded uniform generator: `rnd(lo, hi)`.
    fn uniform(seed: u64) -> impl FnMut(f64, f64) -> f64 {
        let mut s = seed;
        move |lo, hi| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            lo + (hi - lo) * ((s >> 11) as f64 / (1u64 << 53) as f64)
        }
    }

    #[test]
    fn known_angles_are_recovered_within_half_a_degree_on_both_sides() {
        let mut worst: f64 = 0.0;
        let mut rnd = uniform(99);
        for _ in 0..2000 {
            let a = ArmAngles {
                flexion: rnd(-0.9, 2.9),
                abduction: rnd(-0.5, 1.3),
                internal_rotation: rnd(-1.2, 1.2),
                elbow_flexion: rnd(0.2, 2.5),
            };
            // Any torso orientation: a person leaning, turned, lying.
            let torso =
                Rotation3::from_euler_angles(rnd(-0.6, 0.6), rnd(-3.0, 3.0), rnd(-0.6, 0.6));
            for side in [Side::Left, Side::Right] {
                let k = synthesize(
                    side,
                    &a,
                    &torso,
                    rnd(0.3, 0.45),
                    rnd(0.25, 0.35),
                    rnd(0.2, 0.3),
                );
                let got = arm_angles(&k).unwrap();
                for (x, y) in [
                    (got.flexion, a.flexion),
                    (got.abduction, a.abduction),
                    (got.internal_rotation, a.internal_rotation),
                    (got.elbow_flexion, a.elbow_flexion),
                ] {
                    worst = worst.max((x - y).abs().to_degrees());
                }
            }
        }
        println!("worst angle error over 4000 arms: {worst:e}°");
        assert!(worst < 0.5, "worst error {worst}°");
    }

    #[test]
    fn known_wrist_angles_are_recovered_within_half_a_degree() {
        let mut worst: f64 = 0.0;
        let mut rnd = uniform(5);
        for _ in 0..2000 {
            let arm = ArmAngles {
                flexion: rnd(-0.9, 2.9),
                abduction: rnd(-0.5, 1.3),
                internal_rotation: rnd(-1.2, 1.2),
                elbow_flexion: rnd(0.2, 2.5),
            };
            // The human wrist's range of motion: flexion 80°, extension 70°, radial 20°,
            // ulnar 30°, pronation and supination about 85° each.
            let w = WristAngles {
                flexion: rnd(-1.2, 1.4),
                deviation: rnd(-0.5, 0.35),
                pronation: rnd(-1.5, 1.5),
            };
            let torso =
                Rotation3::from_euler_angles(rnd(-0.6, 0.6), rnd(-3.0, 3.0), rnd(-0.6, 0.6));
            for side in [Side::Left, Side::Right] {
                let (k, hand) = synthesize_hand(side, &arm, &w, &torso);
                let measured = arm_angles(&k).unwrap();
                let got = wrist_angles(&k, &measured, &hand).unwrap();
                for (x, y) in [
                    (got.flexion, w.flexion),
                    (got.deviation, w.deviation),
                    (got.pronation, w.pronation),
                ] {
                    worst = worst.max((x - y).abs().to_degrees());
                }
            }
        }
        println!("worst wrist angle error over 4000 hands: {worst:e}°");
        assert!(worst < 0.5, "worst error {worst}°");
    }

    #[test]
    fn wrist_conventions_at_their_landmarks() {
        use std::f64::consts::FRAC_PI_2;
        // Forearm forward (hanging upper arm, elbow 90°), neutral wrist: the hand points
        // forward (−z) and its knuckles line up vertically, index above pinky.
        let arm = ArmAngles {
            flexion: 0.0,
            abduction: 0.0,
            internal_rotation: 0.0,
            elbow_flexion: FRAC_PI_2,
        };
        let at = |flexion, deviation, pronation| {
            synthesize_hand(
                Side::Left,
                &arm,
                &WristAngles {
                    flexion,
                    deviation,
                    pronation,
                },
                &Rotation3::identity(),
            )
        };
        let (k, h) = at(0.0, 0.0, 0.0);
        let mid = (h.index + h.pinky) / 2.0 - k.wrist;
        assert!((mid - V::new(0.0, 0.0, -0.09)).norm() < 1e-9);
        assert!(h.index.y < h.pinky.y, "index above pinky (y is down)");
        // Palmar flexion 90°: the hand bends towards the palm, i.e. towards the body (−x).
        let (k, h) = at(FRAC_PI_2, 0.0, 0.0);
        let mid = (h.index + h.pinky) / 2.0 - k.wrist;
        assert!((mid - V::new(-0.09, 0.0, 0.0)).norm() < 1e-9);
        // Pronation 90°: the palm faces down, so the index knuckle is on the body's side.
        let (_, h) = at(0.0, 0.0, FRAC_PI_2);
        assert!((h.index.y - h.pinky.y).abs() < 1e-9 && h.index.x < h.pinky.x);
        // Knuckles on the wrist: no angles.
        let (k, mut h) = at(0.0, 0.0, 0.0);
        h.index = k.wrist;
        h.pinky = k.wrist;
        assert!(wrist_angles(&k, &arm, &h).is_none());
    }

    #[test]
    fn the_conventions_at_their_landmarks() {
        let torso = Rotation3::identity();
        let at = |flexion, abduction, internal_rotation, elbow_flexion| {
            let a = ArmAngles {
                flexion,
                abduction,
                internal_rotation,
                elbow_flexion,
            };
            synthesize(Side::Left, &a, &torso, 0.4, 0.3, 0.25)
        };
        use std::f64::consts::FRAC_PI_2;
        // Flexion 90°: the elbow straight in front of the shoulder (toward the camera, −z).
        let k = at(FRAC_PI_2, 0.0, 0.0, 0.0);
        assert!((k.elbow - k.shoulder - V::new(0.0, 0.0, -0.3)).norm() < 1e-9);
        // Abduction 90°: out to the person's left (+x).
        let k = at(0.0, FRAC_PI_2, 0.0, 0.0);
        assert!((k.elbow - k.shoulder - V::new(0.3, 0.0, 0.0)).norm() < 1e-9);
        // Hanging arm, elbow 90°, internal rotation 90°: the hand points across the body (−x).
        let k = at(0.0, 0.0, FRAC_PI_2, FRAC_PI_2);
        assert!((k.wrist - k.elbow - V::new(-0.25, 0.0, 0.0)).norm() < 1e-9);
        assert!(
            arm_angles(&ArmKeypoints {
                elbow: k.shoulder,
                ..k
            })
            .is_none(),
            "coincident joints"
        );
    }
}
