//! Inputs and outputs of the elbow MLPs (`tools/train_ik_mlp.py`); these functions must
//! match the trainer's `thesis_features`, `frame_features`, `sequence_features` and
//! `target` exactly.

use super::bones::ArmBones;
use super::Point;

use crate::pose::topology::Side;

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

/// The joints posebridge's MLPs read for one arm (BlazePose world coordinates).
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

/// Shoulder widths the networks are used for (metres). Every input is divided by the
/// width, so a width near zero (a side view, a glitch) would turn them into noise; such
/// arms are filled geometrically instead.
pub const SHOULDER_WIDTHS: std::ops::RangeInclusive<f32> = 0.15..=0.7;

impl ArmContext {
    /// The observed shoulder width, the scale of every network input and output; `None`
    /// outside [`SHOULDER_WIDTHS`].
    ///
    /// ```
    /// use posebridge::ik::{mlp::ArmContext, Point};
    /// use posebridge::pose::topology::Side;
    /// let arm = |width: f32| ArmContext {
    ///     side: Side::Left,
    ///     shoulder: Point::new(width, -0.5, 0.0),
    ///     other_shoulder: Point::new(0.0, -0.5, 0.0),
    ///     wrist: Point::zeros(), own_hip: Point::zeros(), other_hip: Point::zeros(),
    ///     elbow: Point::zeros(), elbow_visibility: 0.1,
    /// };
    /// assert_eq!(arm(0.15).scale(), Some(0.15)); // both bounds included
    /// assert_eq!(arm(0.7).scale(), Some(0.7));
    /// assert_eq!(arm(0.149).scale(), None);
    /// assert_eq!(arm(0.71).scale(), None);
    /// assert_eq!(arm(f32::NAN).scale(), None);
    /// ```
    pub fn scale(&self) -> Option<f32> {
        let width = (self.shoulder - self.other_shoulder).norm();
        SHOULDER_WIDTHS.contains(&width).then_some(width)
    }

    /// `p` minus this shoulder, mirrored, over `scale`.
    fn relative(&self, p: &Point, scale: f32) -> Point {
        self.scaled(&(p - self.shoulder), scale)
    }

    /// A vector mirrored and over `scale`.
    fn scaled(&self, v: &Point, scale: f32) -> Point {
        v.component_mul(&self.side.mirror()) / scale
    }
}

/// Values in posebridge's single-frame MLP input.
pub const POSEBRIDGE_INPUTS: usize = 17;

/// posebridge's single-frame input: wrist, other shoulder, own-side hip, other hip and
/// detected elbow, each relative to this arm's shoulder, mirrored for right arms and over
/// the shoulder width; then the elbow's visibility and the shoulder width in metres.
/// `None` when the shoulder width is implausible ([`ArmContext::scale`]).
///
/// ```
/// use posebridge::ik::{mlp::{posebridge_features, ArmContext}, Point};
/// use posebridge::pose::topology::Side;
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
/// let f = posebridge_features(&arm).unwrap();
/// // The right wrist, 0.1 m further right (−x), reads as +0.1 after mirroring, over the
/// // 0.4 m shoulder width.
/// assert!((f[0] - 0.25).abs() < 1e-6 && (f[1] - 0.75).abs() < 1e-6);
/// assert_eq!(f[15], 0.2);
/// assert!((f[16] - 0.4).abs() < 1e-6);
/// ```
pub fn posebridge_features(arm: &ArmContext) -> Option<[f32; POSEBRIDGE_INPUTS]> {
    let scale = arm.scale()?;
    let mut out = [0.0; POSEBRIDGE_INPUTS];
    let joints = [
        &arm.wrist,
        &arm.other_shoulder,
        &arm.own_hip,
        &arm.other_hip,
        &arm.elbow,
    ];
    for (i, p) in joints.into_iter().enumerate() {
        out[i * 3..i * 3 + 3].copy_from_slice(arm.relative(p, scale).as_slice());
    }
    out[15] = arm.elbow_visibility;
    out[16] = scale;
    Some(out)
}

/// What a stream remembers of one arm for the sequence model
/// ([`crate::ik::history::ArmHistory`] keeps it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct History {
    /// The last confident elbow minus its shoulder (metres).
    pub last_elbow: Point,
    /// The last confident wrist minus its shoulder (metres).
    pub last_wrist: Point,
    /// The detected elbow at the occlusion's first frame (minus its shoulder) minus
    /// `last_elbow`: the detector's bias during this occlusion, plus one frame of motion.
    pub onset: Point,
    /// The calibrated bones.
    pub bones: ArmBones,
    /// Seconds since the confident frame.
    pub age_s: f32,
}

/// Values in the sequence model's input.
pub const SEQUENCE_INPUTS: usize = POSEBRIDGE_INPUTS + 12;

/// The sequence model's input: [`posebridge_features`], then the history's last elbow,
/// last wrist and onset offset (mirrored, over the current shoulder width), its bones
/// over the width, and its age in seconds.
pub fn sequence_features(arm: &ArmContext, history: &History) -> Option<[f32; SEQUENCE_INPUTS]> {
    let scale = arm.scale()?;
    let mut out = [0.0; SEQUENCE_INPUTS];
    out[..POSEBRIDGE_INPUTS].copy_from_slice(&posebridge_features(arm)?);
    for (i, v) in [history.last_elbow, history.last_wrist, history.onset]
        .iter()
        .enumerate()
    {
        let at = POSEBRIDGE_INPUTS + i * 3;
        out[at..at + 3].copy_from_slice(arm.scaled(v, scale).as_slice());
    }
    out[POSEBRIDGE_INPUTS + 9] = history.bones.upper_arm / scale;
    out[POSEBRIDGE_INPUTS + 10] = history.bones.forearm / scale;
    out[POSEBRIDGE_INPUTS + 11] = history.age_s;
    Some(out)
}

/// The elbow from either posebridge network's output (elbow − observed shoulder, mirrored
/// for right arms, over the shoulder width); `None` where the inputs were `None`.
///
/// ```
/// use posebridge::ik::{mlp::{posebridge_elbow, ArmContext}, Point};
/// use posebridge::pose::topology::Side;
/// let arm = ArmContext {
///     side: Side::Right,
///     shoulder: Point::new(-0.2, -0.5, 0.0),
///     other_shoulder: Point::new(0.2, -0.5, 0.0),
///     wrist: Point::zeros(), own_hip: Point::zeros(), other_hip: Point::zeros(),
///     elbow: Point::zeros(), elbow_visibility: 0.1,
/// };
/// let e = posebridge_elbow(&arm, &[0.25, 0.75, 0.0]).unwrap();
/// assert!((e - Point::new(-0.3, -0.2, 0.0)).norm() < 1e-6);
/// ```
pub fn posebridge_elbow(arm: &ArmContext, output: &[f32]) -> Option<Point> {
    let scale = arm.scale()?;
    let v = Point::new(*output.first()?, *output.get(1)?, *output.get(2)?);
    let elbow = arm.shoulder + v.component_mul(&arm.side.mirror()) * scale;
    elbow.iter().all(|c| c.is_finite()).then_some(elbow)
}
