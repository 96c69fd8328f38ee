//! Left/right swaps: a detector that exchanges the labels of the two arms (and sometimes
//! of the shoulders) now and then, detected from the keypoints alone and repaired before
//! the fill (docs/ik.md, "Left/right swaps").
//!
//! A repair is one of four label exchanges: none, the shoulders, the arms (elbows, wrists
//! and hands), or both. Each is scored by how anatomical the relabelled frame is:
//! - the torso: the shoulder line against the hip line, seen along the trunk. A torso does
//!   not twist past ~90°, so a shoulder line pointing against the hips is a swap;
//! - each arm against its shoulder: the upper arm at its bone's length (the request's
//!   bones, else shoulder-width proportions), the wrist within upper arm + forearm, and the
//!   two upper arms of equal length;
//! - in a stream, the motion since the previous (repaired) frame: joints that jump by a
//!   shoulder width and land where the other side's were are an exchange.
//!
//! Every term is a bounded log-likelihood, so no single wild keypoint decides. The best
//! exchange is applied only when it beats the frame as labelled by [`MARGIN_NATS`]; a frame
//! between (arms crossed, hands together) is left as it is and reported `ambiguous`.

use super::bones::ArmBones;
use super::fill::{Frame, MEAN_BONES};
use super::joint::Joint;
use super::Point;
use crate::pose::topology::{index_of, Side};

/// How far (log-likelihood, nats) an exchange must beat the frame as labelled to be applied.
/// Chosen on tools/ik_gen2.py's tuning seed and tools/ik_data.py's calibration slice, never
/// on a scored hold-out (docs/ik.md).
pub const MARGIN_NATS: f32 = 3.0;

/// Weight of the torso term: a shoulder line at angle θ to the hip line scores
/// `TORSO_KAPPA · cos θ`, so a swap of the shoulders gains `2 · TORSO_KAPPA · (−cos θ)`.
const TORSO_KAPPA: f32 = 2.5;
/// The saturation of every residual's cost (nats): a keypoint far off costs at most this.
const CAP_NATS: f32 = 6.0;
/// Positional doubt of a confident keypoint, and of an occluded one (metres).
const SIGMA_CONFIDENT_M: f32 = 0.03;
const SIGMA_OCCLUDED_M: f32 = 0.15;
/// Doubt of a bone from the request, and from shoulder-width proportions (metres).
const SIGMA_BONE_GIVEN_M: f32 = 0.015;
const SIGMA_BONE_ESTIMATED_M: f32 = 0.05;
/// How far a joint may move between frames: a floor plus a speed (m, m/s).
const MOTION_FLOOR_M: f32 = 0.04;
const MOTION_SPEED_M_S: f32 = 2.5;
/// A previous frame older than this says nothing about the current one (seconds).
const MOTION_MAX_GAP_S: f64 = 0.25;
/// A detector's swap lasts a few frames. A repair kept longer than this (seconds) is no
/// longer held up by continuity with itself, only by the anatomy of each frame: so that a
/// wrong repair at a stream's start cannot carry on for the whole stream.
const MAX_CONTINUED_REPAIR_S: f64 = 1.0;

/// Which labels were exchanged between the left and the right side.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Repair {
    /// The two shoulders.
    pub shoulders: bool,
    /// The two arms below the shoulder: elbows, wrists, and the hands' landmarks.
    pub arms: bool,
    /// The rest of the body too (hips, legs, face): with the shoulders and arms, the whole
    /// body mirrored ([`Repair::MIRROR`]). One frame cannot tell a mirrored body from a
    /// person facing the other way; only a stream's continuity can.
    pub body: bool,
}

/// The left/right landmark pairs of the arms below the shoulder (elbow, wrist, pinky,
/// index, thumb), which a detector's swap carries together.
const ARM_PAIRS: [(usize, usize); 5] = [(13, 14), (15, 16), (17, 18), (19, 20), (21, 22)];
const SHOULDERS: (usize, usize) = (11, 12);
/// The rest of the body's pairs: eyes (inner, centre, outer), ears, mouth, hips, knees,
/// ankles, heels, feet.
const BODY_PAIRS: [(usize, usize); 10] = [
    (1, 4),
    (2, 5),
    (3, 6),
    (7, 8),
    (9, 10),
    (23, 24),
    (25, 26),
    (27, 28),
    (29, 30),
    (31, 32),
];

impl Repair {
    /// The four candidate repairs, the frame as labelled first.
    pub const ALL: [Repair; 4] = [
        Repair {
            shoulders: false,
            arms: false,
            body: false,
        },
        Repair {
            shoulders: true,
            arms: false,
            body: false,
        },
        Repair {
            shoulders: false,
            arms: true,
            body: false,
        },
        Repair {
            shoulders: true,
            arms: true,
            body: false,
        },
    ];

    /// Every left/right label exchanged: the whole body mirrored. A stream's tracker
    /// weighs it with [`Repair::ALL`]; one frame does not (it reads as a person facing the
    /// other way, as anatomical as the labels).
    pub const MIRROR: Repair = Repair {
        shoulders: true,
        arms: true,
        body: true,
    };

    /// Whether any label is exchanged.
    pub fn any(self) -> bool {
        self.shoulders || self.arms || self.body
    }

    /// The frame with this repair's labels exchanged.
    pub fn apply(self, frame: &Frame) -> Frame {
        let mut out = *frame;
        self.relabel(&mut out);
        out
    }

    /// Exchanges this repair's labels in any per-landmark list indexed as BlazePose's 33
    /// (a frame, a person's image landmarks, its world landmarks), so that every output
    /// of a person names the same joint the same way. A list too short for a pair keeps
    /// that pair as it is.
    ///
    /// ```
    /// use posebridge::ik::sides::Repair;
    /// let mut names: Vec<usize> = (0..33).collect();
    /// Repair { shoulders: true, arms: false, body: false }.relabel(&mut names);
    /// assert_eq!((names[11], names[12], names[13]), (12, 11, 13));
    /// Repair { shoulders: false, arms: true, body: false }.relabel(&mut names);
    /// assert_eq!((names[13], names[14], names[21], names[22]), (14, 13, 22, 21));
    /// let mut short = vec![0, 1];
    /// Repair::ALL[3].relabel(&mut short); // nothing to exchange below index 11
    /// assert_eq!(short, [0, 1]);
    /// let mut face: Vec<usize> = (0..33).collect();
    /// Repair::MIRROR.relabel(&mut face); // the whole body: eyes and hips too
    /// assert_eq!((face[0], face[1], face[4], face[23]), (0, 4, 1, 24));
    /// ```
    pub fn relabel<T>(self, items: &mut [T]) {
        for (l, r) in self.pairs() {
            if r < items.len() {
                items.swap(l, r);
            }
        }
    }

    /// Whether the landmark at BlazePose index `i` had its label exchanged.
    pub fn moved(self, i: usize) -> bool {
        self.pairs().any(|(l, r)| i == l || i == r)
    }

    /// The metric label of a repair that exchanged something.
    pub fn as_str(self) -> Option<&'static str> {
        match (self.shoulders, self.arms, self.body) {
            (false, false, false) => None,
            (true, false, false) => Some("shoulders"),
            (false, true, false) => Some("arms"),
            (true, true, false) => Some("both"),
            (_, _, true) => Some("mirror"),
        }
    }

    /// The landmark index pairs this repair exchanges.
    fn pairs(self) -> impl Iterator<Item = (usize, usize)> {
        let arms = if self.arms { &ARM_PAIRS[..] } else { &[] };
        let body = if self.body { &BODY_PAIRS[..] } else { &[] };
        self.shoulders
            .then_some(SHOULDERS)
            .into_iter()
            .chain(arms.iter().chain(body).copied())
    }
}

/// Flags the joints whose labels `repair` exchanged (`Joint::side_swapped`).
pub fn mark(joints: &mut [Joint], repair: Repair) {
    if !repair.any() {
        return;
    }
    for j in joints.iter_mut() {
        j.side_swapped = index_of(j.name).is_some_and(|i| repair.moved(i));
    }
}

/// The detector's verdict on one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// The repair applied (none unless the evidence was clear).
    pub repair: Repair,
    /// The best exchange's log-likelihood over the frame as labelled (nats; ≤ 0 when the
    /// labels are the most anatomical reading).
    pub evidence_nats: f32,
    /// An exchange was more likely than the labels, but by less than [`MARGIN_NATS`]:
    /// the frame was left as it is.
    pub ambiguous: bool,
}

impl Decision {
    /// No exchange, nothing to weigh (a frame without shoulders or hips).
    pub const NONE: Decision = Decision {
        repair: Repair {
            shoulders: false,
            arms: false,
            body: false,
        },
        evidence_nats: 0.0,
        ambiguous: false,
    };
}

/// A bounded cost of a residual `x` (in units of its doubt): x²/2 near zero, at most
/// [`CAP_NATS`].
fn cost(x: f32) -> f32 {
    CAP_NATS * (1.0 - (-x * x / (2.0 * CAP_NATS)).exp())
}

fn sigma(visibility: f32, threshold: f32) -> f32 {
    if visibility >= threshold {
        SIGMA_CONFIDENT_M
    } else {
        SIGMA_OCCLUDED_M
    }
}

fn hypot3(a: f32, b: f32, c: f32) -> f32 {
    (a * a + b * b + c * c).sqrt()
}

/// One side's bones for the detector and their doubt: given, else proportions of the
/// shoulder width, else the mean adult's.
fn bones_of(frame: &Frame, given: Option<ArmBones>) -> (ArmBones, f32) {
    if let Some(b) = given.filter(ArmBones::is_plausible) {
        return (b, SIGMA_BONE_GIVEN_M);
    }
    let width = match (frame[SHOULDERS.0], frame[SHOULDERS.1]) {
        (Some(l), Some(r)) => (l.position - r.position).norm(),
        _ => 0.0,
    };
    let b = ArmBones::from_shoulder_width(width).unwrap_or(MEAN_BONES);
    (b, SIGMA_BONE_ESTIMATED_M)
}

/// The shoulder line against the hip line, both seen along the trunk: `TORSO_KAPPA · cos θ`.
fn torso(frame: &Frame) -> f32 {
    let (Some(ls), Some(rs), Some(lh), Some(rh)) = (frame[11], frame[12], frame[23], frame[24])
    else {
        return 0.0;
    };
    let axis = (ls.position + rs.position - lh.position - rh.position) / 2.0;
    let Some(axis) = axis.try_normalize(1e-3) else {
        return 0.0;
    };
    let flat = |v: Point| v - axis * v.dot(&axis);
    let (s, h) = (
        flat(ls.position - rs.position),
        flat(lh.position - rh.position),
    );
    if s.norm() < 0.02 || h.norm() < 0.02 {
        return 0.0; // seen edge-on: the lines have no direction to compare
    }
    TORSO_KAPPA * s.dot(&h) / (s.norm() * h.norm())
}

/// The upper arm's length against its bone, and the wrist's reach, for one side; and the
/// upper arm's measured length and doubt, for the symmetry term.
fn arm(
    frame: &Frame,
    side: Side,
    threshold: f32,
    given: Option<ArmBones>,
) -> (f32, Option<(f32, f32)>) {
    let [s, e, w] = side.arm();
    let Some(shoulder) = frame[s] else {
        return (0.0, None);
    };
    let (bones, bone_doubt) = bones_of(frame, given);
    let ss = sigma(shoulder.visibility, threshold);
    let mut total = 0.0;
    let mut upper = None;
    if let Some(elbow) = frame[e] {
        let se = sigma(elbow.visibility, threshold);
        let length = (elbow.position - shoulder.position).norm();
        total -= cost((length - bones.upper_arm) / hypot3(bone_doubt, ss, se));
        upper = Some((length, se));
    }
    if let Some(wrist) = frame[w] {
        let sw = sigma(wrist.visibility, threshold);
        let reach = (wrist.position - shoulder.position).norm();
        let beyond = (reach - bones.upper_arm - bones.forearm).max(0.0);
        total -= cost(beyond / hypot3(bone_doubt * std::f32::consts::SQRT_2, ss, sw));
    }
    (total, upper)
}

/// How anatomical a frame is as labelled (log-likelihood up to a constant, nats).
fn anatomy(frame: &Frame, threshold: f32, given: [Option<ArmBones>; 2]) -> f32 {
    let (l, lu) = arm(frame, Side::Left, threshold, given[0]);
    let (r, ru) = arm(frame, Side::Right, threshold, given[1]);
    let symmetry = match (lu, ru) {
        (Some((a, sa)), Some((b, sb))) => -cost((a - b) / hypot3(0.02, sa, sb)),
        _ => 0.0,
    };
    torso(frame) + l + r + symmetry
}

/// How well `frame` continues `previous`, `dt_s` later: each arm joint's step against how
/// far a person moves in that time.
fn motion(previous: &Frame, frame: &Frame, dt_s: f32, threshold: f32) -> f32 {
    let step = MOTION_FLOOR_M + MOTION_SPEED_M_S * dt_s.max(0.0);
    let mut total = 0.0;
    let joints = [SHOULDERS.0, SHOULDERS.1, 13, 14, 15, 16];
    for i in joints {
        if let (Some(a), Some(b)) = (previous[i], frame[i]) {
            let doubt = hypot3(
                step,
                sigma(a.visibility, threshold),
                sigma(b.visibility, threshold),
            );
            total -= cost((b.position - a.position).norm() / doubt);
        }
    }
    total
}

/// The best of `candidates` (the labels as given first) by `scores`, applied if it beats
/// the labels by [`MARGIN_NATS`].
fn decide(candidates: &[Repair], scores: &[f32]) -> Decision {
    let (best, top) =
        scores
            .iter()
            .enumerate()
            .skip(1)
            .fold((0, f32::NEG_INFINITY), |(bi, bs), (i, s)| {
                if *s > bs {
                    (i, *s)
                } else {
                    (bi, bs)
                }
            });
    let evidence = top - scores[0];
    if !evidence.is_finite() {
        return Decision::NONE;
    }
    Decision {
        repair: if evidence > MARGIN_NATS {
            candidates[best]
        } else {
            Repair::default()
        },
        evidence_nats: evidence,
        ambiguous: evidence > 0.0 && evidence <= MARGIN_NATS,
    }
}

/// One frame on its own (`POST /v1/keypoints`, `/v1/frames`): the best repair, if the
/// evidence is clear. `given` are the request's bones, left then right (by their true
/// side: they stay with the side they name).
pub fn detect(frame: &Frame, threshold: f32, given: [Option<ArmBones>; 2]) -> Decision {
    let scores = Repair::ALL.map(|r| anatomy(&r.apply(frame), threshold, given));
    decide(&Repair::ALL, &scores)
}

/// What a stream's tracker weighs: the four readings of one frame, and the whole body
/// mirrored, which only continuity tells from the labels.
const STREAM_CANDIDATES: [Repair; 5] = [
    Repair::ALL[0],
    Repair::ALL[1],
    Repair::ALL[2],
    Repair::ALL[3],
    Repair::MIRROR,
];

/// A stream's detector: each frame also weighed against the previous one as it was
/// repaired, so that a sudden exchange of the arms between two frames is seen as one.
#[derive(Clone, Debug, Default)]
pub struct SideTracker {
    previous: Option<(Frame, f64)>,
    /// When the current run of repaired frames began.
    repaired_since: Option<f64>,
}

impl SideTracker {
    /// Takes one frame at `now_s` (seconds, increasing) and returns the verdict; the
    /// repaired frame is remembered for the next one.
    pub fn observe(
        &mut self,
        frame: &Frame,
        threshold: f32,
        given: [Option<ArmBones>; 2],
        now_s: f64,
    ) -> Decision {
        let stale = self
            .repaired_since
            .is_some_and(|since| now_s - since > MAX_CONTINUED_REPAIR_S);
        let previous = self
            .previous
            .filter(|(_, at)| !stale && (0.0..=MOTION_MAX_GAP_S).contains(&(now_s - at)));
        // A mirrored body is as anatomical as its labels: only continuity can weigh it.
        let candidates = if previous.is_some() {
            &STREAM_CANDIDATES[..]
        } else {
            &STREAM_CANDIDATES[..4]
        };
        let mut scores = [0.0; STREAM_CANDIDATES.len()];
        for (score, r) in scores.iter_mut().zip(candidates) {
            let f = r.apply(frame);
            let continuity = previous
                .as_ref()
                .map_or(0.0, |(p, at)| motion(p, &f, (now_s - at) as f32, threshold));
            *score = anatomy(&f, threshold, given) + continuity;
        }
        let decision = decide(candidates, &scores[..candidates.len()]);
        self.previous = Some((decision.repair.apply(frame), now_s));
        self.repaired_since = match (decision.repair.any(), self.repaired_since) {
            (true, Some(since)) => Some(since),
            (true, None) => Some(now_s),
            (false, _) => None,
        };
        decision
    }
}

#[cfg(test)]
#[path = "sides_tests.rs"]
mod tests;
