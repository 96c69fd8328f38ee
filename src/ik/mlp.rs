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

/// The joints posebridge's MLP reads for one arm (BlazePose world coordinates).
#[derive(Clone, Copy, Debug)]
pub struct ArmContext {
    pub side: Side,
    pub shoulder: Point,
    pub wrist: Point,
    pub other_shoulder: Point,
    pub own_hip: Point,
    pub other_hip: Point,
    /// The detected elbow, however unsure.
    pub elbow: Point,
    pub elbow_visibility: f32,
}

/// Values in posebridge's MLP input.
pub const POSEBRIDGE_INPUTS: usize = 16;

/// posebridge's input: wrist, other shoulder, own-side hip, other hip and detected elbow,
/// each relative to this arm's shoulder and mirrored for right arms, then the elbow's
/// visibility.
///
/// ```
/// use posebridge::ik::{mlp::{posebridge_features, ArmContext, Side}, Point};
/// let arm = ArmContext {
///     side: Side::Right,
///     shoulder: Point::new(-0.2, -0.5, 0.0),
///     wrist: Point::new(-0.3, -0.2, 0.0),
///     other_shoulder: Point::new(0.2, -0.5, 0.0),
///     own_hip: Point::new(-0.1, 0.0, 0.0),
///     other_hip: Point::new(0.1, 0.0, 0.0),
///     elbow: Point::new(-0.25, -0.35, 0.0),
///     elbow_visibility: 0.2,
/// };
/// let f = posebridge_features(&arm);
/// // The right wrist, 0.1 m further right (−x), reads as +0.1 after mirroring.
/// assert!((f[0] - 0.1).abs() < 1e-6 && (f[1] - 0.3).abs() < 1e-6);
/// assert_eq!(f[15], 0.2);
/// ```
pub fn posebridge_features(arm: &ArmContext) -> [f32; POSEBRIDGE_INPUTS] {
    let m = arm.side.mirror();
    let mut out = [0.0; POSEBRIDGE_INPUTS];
    let joints = [
        &arm.wrist,
        &arm.other_shoulder,
        &arm.own_hip,
        &arm.other_hip,
        &arm.elbow,
    ];
    for (i, p) in joints.into_iter().enumerate() {
        let v = (p - arm.shoulder).component_mul(&m);
        out[i * 3..i * 3 + 3].copy_from_slice(v.as_slice());
    }
    out[15] = arm.elbow_visibility;
    out
}

/// Values in the sequence model's input.
pub const SEQUENCE_INPUTS: usize = POSEBRIDGE_INPUTS + 4;

/// The sequence model's input: [`posebridge_features`], then the last confident elbow
/// relative to its shoulder (mirrored like the rest) and how long ago it was, in seconds.
pub fn sequence_features(
    arm: &ArmContext,
    last_elbow_from_shoulder: &Point,
    age_s: f32,
) -> [f32; SEQUENCE_INPUTS] {
    let mut out = [0.0; SEQUENCE_INPUTS];
    out[..POSEBRIDGE_INPUTS].copy_from_slice(&posebridge_features(arm));
    let last = last_elbow_from_shoulder.component_mul(&arm.side.mirror());
    out[POSEBRIDGE_INPUTS..POSEBRIDGE_INPUTS + 3].copy_from_slice(last.as_slice());
    out[POSEBRIDGE_INPUTS + 3] = age_s;
    out
}

/// The elbow from posebridge's output (elbow − shoulder, mirrored for right arms).
pub fn posebridge_elbow(side: Side, shoulder: &Point, output: &[f32]) -> Point {
    shoulder + Point::new(output[0], output[1], output[2]).component_mul(&side.mirror())
}
