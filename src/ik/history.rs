//! A stream's memory of one arm: its bones calibrated over confident frames, the last
//! frame in which shoulder, elbow and wrist were all confident, and how the detector's
//! elbow moved when it lost confidence (the sequence model's history). The evaluation
//! and the teleop session share this code.

use super::bones::{ArmBones, BoneCalibrator};
use super::fill::{Frame, Observed};
use super::mlp::History;
use super::Point;
use crate::pose::topology::Side;

/// The oldest confident frame the sequence model is given (seconds): the longest
/// occlusion it was trained on (`MAX_AGE` in `tools/train_ik_mlp.py`). Older than that,
/// the single-frame model fills instead.
pub const MAX_AGE_S: f32 = 1.5;

#[derive(Clone, Copy, Debug)]
struct Confident {
    elbow: Point,
    wrist: Point,
    at_s: f64,
}

/// One arm's history in a stream.
#[derive(Clone, Debug)]
pub struct ArmHistory {
    calibrator: BoneCalibrator,
    last: Option<Confident>,
    onset: Option<Point>,
}

impl ArmHistory {
    /// A history calibrating bones over the last `window` confident frames.
    pub fn new(window: usize) -> Self {
        Self {
            calibrator: BoneCalibrator::new(window),
            last: None,
            onset: None,
        }
    }

    /// The calibrated bones, once enough confident frames were seen.
    pub fn bones(&self) -> Option<ArmBones> {
        self.calibrator.bones()
    }

    /// Takes one frame at time `now_s` (seconds, any origin, increasing) and returns the
    /// history the sequence model needs when this frame's elbow is to be filled: `None` if
    /// the elbow is confident, no confident frame is known, it is older than
    /// [`MAX_AGE_S`], or the bones are not calibrated yet.
    ///
    /// ```
    /// use posebridge::ik::{fill::{Frame, Observed}, history::ArmHistory, Point};
    /// use posebridge::pose::topology::Side;
    /// let frame = |elbow_visibility: f32| {
    ///     let mut f: Frame = [None; 33];
    ///     let mut put = |i: usize, p: Point, visibility| f[i] = Some(Observed { position: p, visibility });
    ///     put(11, Point::new(0.2, -0.5, 0.0), 0.9);
    ///     put(13, Point::new(0.2, -0.2, 0.0), elbow_visibility);
    ///     put(15, Point::new(0.2, 0.05, 0.0), 0.9);
    ///     f
    /// };
    /// let mut h = ArmHistory::new(30);
    /// assert!(h.observe(&frame(0.2), Side::Left, 0.5, 0.0).is_none()); // nothing known yet
    /// assert!(h.observe(&frame(0.9), Side::Left, 0.5, 0.1).is_none()); // confident
    /// assert!(h.observe(&frame(0.2), Side::Left, 0.5, 0.2).is_none()); // bones not calibrated
    /// for i in 0..5 {
    ///     h.observe(&frame(0.9), Side::Left, 0.5, 0.3 + 0.01 * i as f64);
    /// }
    /// assert!((h.bones().unwrap().upper_arm - 0.3).abs() < 1e-6);
    /// let got = h.observe(&frame(0.2), Side::Left, 0.5, 0.44).unwrap();
    /// assert!((got.age_s - 0.1).abs() < 1e-5 && got.onset.norm() < 1e-6);
    /// assert!(h.observe(&frame(0.2), Side::Left, 0.5, 1.84).is_some()); // 1.5 s: included
    /// assert!(h.observe(&frame(0.2), Side::Left, 0.5, 1.85).is_none()); // too old
    /// ```
    pub fn observe(
        &mut self,
        frame: &Frame,
        side: Side,
        threshold: f32,
        now_s: f64,
    ) -> Option<History> {
        let [s, e, w] = side.arm();
        let shoulder = frame[s].map(|o| o.position);
        let confident = |o: Option<Observed>| o.filter(|o| o.visibility >= threshold);
        if let (Some(cs), Some(ce), Some(cw)) = (
            confident(frame[s]),
            confident(frame[e]),
            confident(frame[w]),
        ) {
            self.calibrator
                .observe(&cs.position, &ce.position, &cw.position);
            self.last = Some(Confident {
                elbow: ce.position - cs.position,
                wrist: cw.position - cs.position,
                at_s: now_s,
            });
            self.onset = None;
            return None;
        }
        if confident(frame[e]).is_some() {
            return None; // a confident elbow needs no fill
        }
        let last = self.last?;
        if self.onset.is_none() {
            // The first frame of this occlusion: how far the detection jumped from the
            // last confident elbow.
            if let (Some(shoulder), Some(elbow)) = (shoulder, frame[e]) {
                self.onset = Some(elbow.position - shoulder - last.elbow);
            }
        }
        let age_s = (now_s - last.at_s) as f32;
        if !(0.0..=MAX_AGE_S).contains(&age_s) {
            return None;
        }
        Some(History {
            last_elbow: last.elbow,
            last_wrist: last.wrist,
            onset: self.onset?,
            bones: self.calibrator.bones()?,
            age_s,
        })
    }
}
