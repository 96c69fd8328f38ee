//! The lengths of a person's arm bones.
//!
//! Proportions, for when nothing better is known, are ratios of mean adult dimensions in
//! the 1988 US Army anthropometric survey (ANSUR; Gordon et al., 1989, NATICK/TR-89/044),
//! men and women pooled: biacromial breadth ≈ 38.9 cm, acromion–radiale (upper arm) ≈
//! 31.9 cm, radiale–stylion (forearm) ≈ 25.5 cm. BlazePose's shoulder landmarks sit a
//! little inside the acromia, so these ratios slightly overestimate; calibration over
//! confident frames replaces them as soon as it can.

use super::Point;

/// Upper arm / shoulder width (ANSUR means, pooled).
pub const UPPER_ARM_PER_SHOULDER_WIDTH: f32 = 31.9 / 38.9;
/// Forearm / shoulder width (ANSUR means, pooled).
pub const FOREARM_PER_SHOULDER_WIDTH: f32 = 25.5 / 38.9;

/// Shoulder–elbow and elbow–wrist lengths in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmBones {
    pub upper_arm: f32,
    pub forearm: f32,
}

/// Where a set of bone lengths came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoneSource {
    /// Given by the client.
    Given,
    /// Measured over confident frames.
    Calibrated,
    /// Estimated from shoulder width and body proportions.
    Proportions,
}

impl ArmBones {
    /// Bone lengths from shoulder width by body proportions; `None` for a width that is
    /// not a plausible adult or child shoulder (0.15–0.7 m).
    ///
    /// ```
    /// use posebridge::ik::bones::ArmBones;
    /// let b = ArmBones::from_shoulder_width(0.389).unwrap();
    /// assert!((b.upper_arm - 0.319).abs() < 1e-3 && (b.forearm - 0.255).abs() < 1e-3);
    /// assert!(ArmBones::from_shoulder_width(0.15).is_some()); // lower bound included
    /// assert!(ArmBones::from_shoulder_width(0.149).is_none());
    /// assert!(ArmBones::from_shoulder_width(f32::NAN).is_none());
    /// ```
    pub fn from_shoulder_width(width: f32) -> Option<Self> {
        (0.15..=0.7).contains(&width).then_some(Self {
            upper_arm: width * UPPER_ARM_PER_SHOULDER_WIDTH,
            forearm: width * FOREARM_PER_SHOULDER_WIDTH,
        })
    }

    /// Whether both lengths are plausible human bones (5 cm to 60 cm).
    ///
    /// ```
    /// use posebridge::ik::bones::ArmBones;
    /// assert!(ArmBones { upper_arm: 0.30, forearm: 0.25 }.is_plausible());
    /// assert!(ArmBones { upper_arm: 0.60, forearm: 0.05 }.is_plausible()); // both bounds included
    /// assert!(!ArmBones { upper_arm: 0.61, forearm: 0.25 }.is_plausible());
    /// assert!(!ArmBones { upper_arm: 0.30, forearm: f32::INFINITY }.is_plausible());
    /// ```
    pub fn is_plausible(&self) -> bool {
        let ok = |l: f32| (0.05..=0.6).contains(&l);
        ok(self.upper_arm) && ok(self.forearm)
    }
}

/// Running calibration of one arm's bone lengths from frames in which shoulder, elbow and
/// wrist are all confident. Uses the median of the last `window` measurements, so a few
/// bad frames (a swapped joint, a depth glitch) do not move it.
#[derive(Clone, Debug)]
pub struct BoneCalibrator {
    window: usize,
    upper: Vec<f32>,
    fore: Vec<f32>,
}

fn median(values: &[f32]) -> f32 {
    let mut v = values.to_vec();
    v.sort_by(f32::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    }
}

impl BoneCalibrator {
    /// Frames needed before [`BoneCalibrator::bones`] answers.
    pub const MIN_FRAMES: usize = 5;

    /// A calibrator over the last `window` confident frames (at least `MIN_FRAMES`).
    pub fn new(window: usize) -> Self {
        Self {
            window: window.max(Self::MIN_FRAMES),
            upper: Vec::new(),
            fore: Vec::new(),
        }
    }

    /// Adds one confident frame; implausible lengths are ignored.
    pub fn observe(&mut self, shoulder: &Point, elbow: &Point, wrist: &Point) {
        let measured = ArmBones {
            upper_arm: (elbow - shoulder).norm(),
            forearm: (wrist - elbow).norm(),
        };
        if !measured.is_plausible() {
            return;
        }
        for (list, value) in [
            (&mut self.upper, measured.upper_arm),
            (&mut self.fore, measured.forearm),
        ] {
            if list.len() == self.window {
                list.remove(0);
            }
            list.push(value);
        }
    }

    /// The calibrated lengths, once `MIN_FRAMES` confident frames have been seen.
    pub fn bones(&self) -> Option<ArmBones> {
        (self.upper.len() >= Self::MIN_FRAMES).then(|| ArmBones {
            upper_arm: median(&self.upper),
            forearm: median(&self.fore),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calibration_is_robust_to_outliers() {
        let mut c = BoneCalibrator::new(9);
        let s = Point::new(0.0, 0.0, 0.0);
        for i in 0..8 {
            assert_eq!(c.bones().is_some(), i >= BoneCalibrator::MIN_FRAMES);
            let e = Point::new(0.30, 0.0, 0.0);
            // Every third frame has a glitched wrist 10 cm too far.
            let w = Point::new(0.30, if i % 3 == 0 { 0.35 } else { 0.25 }, 0.0);
            c.observe(&s, &e, &w);
        }
        let b = c.bones().unwrap();
        assert!(
            (b.upper_arm - 0.30).abs() < 1e-6 && (b.forearm - 0.25).abs() < 1e-6,
            "{b:?}"
        );
        // A physically impossible frame is ignored.
        c.observe(&s, &Point::new(5.0, 0.0, 0.0), &Point::new(5.0, 0.2, 0.0));
        assert!((c.bones().unwrap().upper_arm - 0.30).abs() < 1e-6);
    }
}
