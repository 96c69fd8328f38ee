//! How far a filled joint is expected to be from the truth: the doubt in the bones, what
//! the two-bone geometry guarantees for an elbow ([`Anchor`]), and the network's elbow
//! drawn toward it ([`blend`]). The figures' reliability is in docs/ik.md.

use super::bones::ArmBones;
use super::geometric::{circle, solve_elbow, Circle};
use super::mlp::Prediction;
use super::Point;

/// How far bone lengths may be off, as a distance of the elbow (metres): bones the client
/// gave, and bones from proportions of shoulder width (ANSUR's spread of arm length at
/// a given shoulder width).
pub const BONE_DOUBT_GIVEN_M: f32 = 0.01;
/// See [`BONE_DOUBT_GIVEN_M`].
pub const BONE_DOUBT_ESTIMATED_M: f32 = 0.04;

/// Added (in quadrature) to the expected error of a blended elbow (metres).
pub const ERROR_FLOOR_M: f32 = 0.03;

/// A geometric elbow's expected error per metre of its circle's radius, plus the bones'
/// doubt: the swivel from an occluded detection is about this good (docs/ik.md).
pub const GEOMETRIC_ERROR_PER_RADIUS: f32 = 0.6;

/// A filled wrist's expected error per metre of forearm (docs/ik.md).
pub const WRIST_ERROR_PER_FOREARM: f32 = 0.45;

/// What the geometry guarantees for an elbow: a point and how far from the truth it is
/// expected to be.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Anchor {
    pub elbow: Point,
    pub expected_error_m: f32,
}

impl Anchor {
    /// The two-bone solution with the occluded detection as the swivel hint (on the
    /// bones' circle); without a detection, the circle's centre (the swivel unknown), at
    /// most a radius off. `None` for a wrist on the shoulder or implausible bones.
    pub fn of(
        shoulder: &Point,
        wrist: &Point,
        bones: &ArmBones,
        detected: Option<&Point>,
        bone_doubt_m: f32,
    ) -> Option<Self> {
        let ring = circle(shoulder, wrist, bones)?;
        Some(
            match detected.and_then(|d| solve_elbow(shoulder, wrist, bones, d)) {
                Some(sol) => Anchor {
                    elbow: sol.elbow,
                    expected_error_m: geometric_error(&ring, bone_doubt_m),
                },
                None => Anchor {
                    elbow: ring.centre,
                    expected_error_m: ring.radius.hypot(bone_doubt_m),
                },
            },
        )
    }
}

/// The default fill: the network's elbow drawn toward what the geometry guarantees
/// ([`Anchor`]), weighted by inverse variance. Where the network is sure, its elbow
/// stands; where it doubts more than the geometry does, the elbow moves to the anchor,
/// and the expected error is the combination's.
///
/// ```
/// use posebridge::ik::{fill::{blend, Anchor, ERROR_FLOOR_M}, mlp::Prediction, Point};
/// let anchor = Anchor { elbow: Point::zeros(), expected_error_m: 0.1 };
/// let sure = blend(&Prediction { elbow: Point::y() * 0.1, expected_error_m: 0.0 }, &anchor);
/// assert_eq!(sure.elbow, Point::y() * 0.1);
/// let even = blend(&Prediction { elbow: Point::y() * 0.1, expected_error_m: 0.1 }, &anchor);
/// assert!((even.elbow - Point::y() * 0.05).norm() < 1e-6);
/// let combined = (0.1 / 2f32.sqrt()).hypot(ERROR_FLOOR_M);
/// assert!((even.expected_error_m - combined).abs() < 1e-6);
/// // A straight arm with exact bones: the anchor is the elbow.
/// let exact = Anchor { expected_error_m: 0.0, ..anchor };
/// let p = blend(&Prediction { elbow: Point::y(), expected_error_m: 0.2 }, &exact);
/// assert_eq!((p.elbow, p.expected_error_m), (Point::zeros(), ERROR_FLOOR_M));
/// ```
pub fn blend(prediction: &Prediction, anchor: &Anchor) -> Prediction {
    let (a, e) = (anchor.expected_error_m, prediction.expected_error_m);
    let total = a * a + e * e;
    if total <= 0.0 {
        return *prediction;
    }
    let w = a * a / total;
    // Nothing removes the observed shoulder's own noise: the smallest errors are larger
    // than both estimates say (docs/ik.md, the reliability tables' first deciles).
    Prediction {
        elbow: anchor.elbow + (prediction.elbow - anchor.elbow) * w,
        expected_error_m: (e * a / total.sqrt()).hypot(ERROR_FLOOR_M),
    }
}

/// The expected error of a geometric elbow on `ring`.
pub fn geometric_error(ring: &Circle, bone_doubt_m: f32) -> f32 {
    GEOMETRIC_ERROR_PER_RADIUS * ring.radius + bone_doubt_m
}
