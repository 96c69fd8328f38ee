//! Inputs and outputs of the elbow MLPs (`tools/train_ik_mlp.py`); these functions must
//! match the trainer's `features` and `targets` exactly.

use super::Point;

/// Which arm.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    /// Right arms are mirrored onto left ones (x → −x), so one network serves both.
    fn mirror(self) -> Point {
        match self {
            Side::Left => Point::new(1.0, 1.0, 1.0),
            Side::Right => Point::new(-1.0, 1.0, 1.0),
        }
    }
}

/// The thesis replica's input: shoulder and wrist, hip-centred world coordinates.
pub fn thesis_features(shoulder: &Point, wrist: &Point) -> [f32; 6] {
    [
        shoulder.x, shoulder.y, shoulder.z, wrist.x, wrist.y, wrist.z,
    ]
}

/// posebridge's input: wrist, other shoulder, own-side hip and other hip, each relative to
/// this arm's shoulder, mirrored for right arms.
///
/// ```
/// use posebridge::ik::{mlp::{posebridge_features, Side}, Point};
/// let s = Point::new(-0.2, -0.5, 0.0);
/// let f = posebridge_features(Side::Right, &s, &Point::new(-0.3, -0.2, 0.0), &Point::new(0.2, -0.5, 0.0),
///                             &Point::new(-0.1, 0.0, 0.0), &Point::new(0.1, 0.0, 0.0));
/// // The right wrist, 0.1 m further right (−x), reads as +0.1 after mirroring.
/// assert!((f[0] - 0.1).abs() < 1e-6 && (f[1] - 0.3).abs() < 1e-6);
/// ```
pub fn posebridge_features(
    side: Side,
    shoulder: &Point,
    wrist: &Point,
    other_shoulder: &Point,
    own_hip: &Point,
    other_hip: &Point,
) -> [f32; 12] {
    let m = side.mirror();
    let mut out = [0.0; 12];
    for (i, p) in [wrist, other_shoulder, own_hip, other_hip]
        .into_iter()
        .enumerate()
    {
        let v = (p - shoulder).component_mul(&m);
        out[i * 3..i * 3 + 3].copy_from_slice(v.as_slice());
    }
    out
}

/// The elbow from posebridge's output (elbow − shoulder, mirrored for right arms).
pub fn posebridge_elbow(side: Side, shoulder: &Point, output: &[f32]) -> Point {
    shoulder + Point::new(output[0], output[1], output[2]).component_mul(&side.mirror())
}
