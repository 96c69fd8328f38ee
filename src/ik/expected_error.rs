//! How far a filled joint is expected to be from the truth: the doubt in the bones, what
//! the two-bone geometry guarantees for an elbow ([`Anchor`]), and the network's elbow
//! drawn toward it ([`blend`]), and the map that calibrates the result ([`ErrorMap`]). The
//! figures' reliability is in docs/ik.md.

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

/// A geometric elbow's expected error per metre of its circle's radius, plus the bones'
/// doubt: the swivel from an occluded detection is about this good (docs/ik.md).
pub const GEOMETRIC_ERROR_PER_RADIUS: f32 = 0.6;

/// How much more the blend ([`blend`]) doubts the anchor than its own expected error says.
/// The network reads the same low-visibility detection the anchor is built from, so the
/// two errors are not independent, and an inverse-variance blend of them would count the
/// detection twice. Chosen on the training generator's calibration slice and on a
/// separate seed of the second generator that no table reports (docs/ik.md).
pub const ANCHOR_DOUBT_IN_BLEND: f32 = 2.0;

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
/// ([`Anchor`]), weighted by inverse variance, the anchor's error taken
/// [`ANCHOR_DOUBT_IN_BLEND`] times. Where the network is sure, its elbow stands; where it
/// doubts more than the geometry does, the elbow moves to the anchor.
///
/// The returned `expected_error_m` is *raw*, before [`ErrorMap`]: the combination's
/// error, grown by how far the two disagree beyond what their own errors allow (with
/// errors e and a, the two should lie within about √(e² + a²) of each other; a network
/// confidently far from the geometry is outside what it has seen, and both its elbow and
/// its own error are then in doubt).
///
/// ```
/// use posebridge::ik::{fill::{blend, Anchor}, mlp::Prediction, Point};
/// use posebridge::ik::expected_error::ANCHOR_DOUBT_IN_BLEND;
/// // An anchor that weighs as an error of 0.1 m in the blend.
/// let anchor = Anchor { elbow: Point::zeros(), expected_error_m: 0.1 / ANCHOR_DOUBT_IN_BLEND };
/// let sure = blend(&Prediction { elbow: Point::y() * 0.1, expected_error_m: 0.0 }, &anchor);
/// assert_eq!(sure.elbow, Point::y() * 0.1);
/// let even = blend(&Prediction { elbow: Point::y() * 0.1, expected_error_m: 0.1 }, &anchor);
/// assert!((even.elbow - Point::y() * 0.05).norm() < 1e-6);
/// assert!((even.expected_error_m - 0.1 / 2f32.sqrt()).abs() < 1e-6);
/// // Twice as far apart as their errors allow: the combined error doubles.
/// let far = blend(&Prediction { elbow: Point::y() * 0.2 * 2f32.sqrt(), expected_error_m: 0.1 }, &anchor);
/// assert!((far.expected_error_m - 0.2 / 2f32.sqrt()).abs() < 1e-6);
/// // A straight arm with exact bones: the anchor is the elbow.
/// let exact = Anchor { expected_error_m: 0.0, ..anchor };
/// let p = blend(&Prediction { elbow: Point::y(), expected_error_m: 0.2 }, &exact);
/// assert_eq!(p.elbow, Point::zeros());
/// ```
pub fn blend(prediction: &Prediction, anchor: &Anchor) -> Prediction {
    let (a, e) = (
        anchor.expected_error_m * ANCHOR_DOUBT_IN_BLEND,
        prediction.expected_error_m,
    );
    let total = a * a + e * e;
    if total <= 0.0 {
        return *prediction;
    }
    let w = a * a / total;
    let apart = (prediction.elbow - anchor.elbow).norm() / total.sqrt();
    Prediction {
        elbow: anchor.elbow + (prediction.elbow - anchor.elbow) * w,
        expected_error_m: e * a / total.sqrt() * apart.max(1.0),
    }
}

/// How many times the training generator's calibrated error a served one is: the one
/// scalar of [`ErrorMap::SERVED`] not fitted on the training generator.
///
/// At every value of every one-frame feature measured (raw estimate, the network's and
/// the anchor's errors, their distance, the circle's radius, the detection's residual
/// off the circle and its visibility, the network's distance off the circle, a
/// Mahalanobis novelty against the calibration slice, and a 50-nearest-neighbour
/// regression on all of them), the second generator's elbows are about twice as far off
/// as the training generator's (docs/ik.md, "Calibration on both generators"). No map
/// fitted on the training generator can see that, and ±30 % on both would need the gap
/// below 1.3 / 0.7 = 1.86. So the knots keep the training generator's figures and this
/// factor splits the difference: chosen on tuning data only (the calibration slice and
/// tools/ik_gen2.py's seed 5555, `posebridge ik-eval --tune-margin`) as the factor whose
/// worst decile over both generators and the three served fills is smallest. It errs
/// toward a larger figure in distribution, where the governor then holds more.
pub const OUT_OF_DISTRIBUTION_MARGIN: f32 = 1.66;

/// A monotone map from a blended elbow's raw expected error ([`blend`]) to the error
/// served as `expected_error_m`, one for bones the client (or a stream's calibration)
/// gave and one for bones from proportions: linear between knots (raw, observed) fitted
/// on a calibration slice of the training generator (`posebridge ik-eval --calibrate`,
/// by decile, made monotone), flat below the first knot, then times `margin`. Beyond the
/// last knot it grows one for one with the raw value: the slice has no elbows there to
/// say more, and a figure shrunk by a guess would let the governor drive on a worse fill.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorMap {
    /// (raw, served) metres, both increasing, for bones from proportions.
    pub estimated_bones: &'static [(f32, f32)],
    /// The same for given (or calibrated) bones.
    pub given_bones: &'static [(f32, f32)],
    /// The factor on the knots' value ([`OUT_OF_DISTRIBUTION_MARGIN`] when served).
    pub margin: f32,
}

impl ErrorMap {
    /// The raw estimate as it is (what `--calibrate` fits on).
    pub const IDENTITY: ErrorMap = ErrorMap {
        estimated_bones: &[],
        given_bones: &[],
        margin: 1.0,
    };

    /// The knots fitted on `.local/ik_calibration.json` (tools/ik_data.py's fourth seed;
    /// neither generator's hold-outs) by `posebridge ik-eval --calibrate`, without the
    /// margin (what `--tune-margin` scales).
    pub const FITTED: ErrorMap = ErrorMap {
        estimated_bones: &SERVED_ESTIMATED_BONES,
        given_bones: &SERVED_GIVEN_BONES,
        margin: 1.0,
    };

    /// The served map: [`ErrorMap::FITTED`] times [`OUT_OF_DISTRIBUTION_MARGIN`].
    pub const SERVED: ErrorMap = ErrorMap {
        margin: OUT_OF_DISTRIBUTION_MARGIN,
        ..ErrorMap::FITTED
    };

    /// The served error for a raw one.
    ///
    /// ```
    /// use posebridge::ik::expected_error::ErrorMap;
    /// let knots = &[(0.02, 0.03), (0.04, 0.05)];
    /// let m = ErrorMap { estimated_bones: knots, given_bones: &[], margin: 1.0 };
    /// assert_eq!(m.apply(0.01, false), 0.03); // flat below
    /// assert!((m.apply(0.03, false) - 0.04).abs() < 1e-6); // linear between
    /// assert!((m.apply(0.08, false) - 0.09).abs() < 1e-6); // one for one beyond
    /// assert_eq!(m.apply(0.07, true), 0.07); // no knots: as it is
    /// let wide = ErrorMap { margin: 2.0, ..m };
    /// assert!((wide.apply(0.03, false) - 0.08).abs() < 1e-6); // then times the margin
    /// ```
    pub fn apply(&self, raw: f32, given_bones: bool) -> f32 {
        self.knots(raw, given_bones) * self.margin
    }

    fn knots(&self, raw: f32, given_bones: bool) -> f32 {
        let knots = if given_bones {
            self.given_bones
        } else {
            self.estimated_bones
        };
        let (Some(&(x0, y0)), Some(&(xn, yn))) = (knots.first(), knots.last()) else {
            return raw;
        };
        if raw <= x0 {
            return y0;
        }
        if raw >= xn {
            return yn + (raw - xn);
        }
        for pair in knots.windows(2) {
            let [(xa, ya), (xb, yb)] = [pair[0], pair[1]];
            if raw <= xb {
                let t = if xb > xa { (raw - xa) / (xb - xa) } else { 1.0 };
                return ya + (yb - ya) * t;
            }
        }
        yn
    }

    /// Knots from (raw, observed) pairs: one per decile of raw (its mean raw, its mean
    /// observed), then pooled where observed would fall (pool-adjacent-violators), so the
    /// map is monotone. Empty for fewer than ten pairs.
    pub fn fit(pairs: &[(f64, f64)]) -> Vec<(f64, f64)> {
        let mut v = pairs.to_vec();
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
        let n = v.len();
        if n < 10 {
            return Vec::new();
        }
        // (sum raw, sum observed, count) per block.
        let mut blocks: Vec<(f64, f64, f64)> = Vec::new();
        for k in 0..10 {
            let d = &v[k * n / 10..(k + 1) * n / 10];
            let mut b = (
                d.iter().map(|p| p.0).sum::<f64>(),
                d.iter().map(|p| p.1).sum::<f64>(),
                d.len() as f64,
            );
            while let Some(&last) = blocks.last() {
                if last.1 / last.2 < b.1 / b.2 {
                    break;
                }
                blocks.pop();
                b = (b.0 + last.0, b.1 + last.1, b.2 + last.2);
            }
            blocks.push(b);
        }
        blocks.iter().map(|b| (b.0 / b.2, b.1 / b.2)).collect()
    }
}

/// [`ErrorMap::SERVED`]'s knots (raw, served), metres, for bones from proportions.
const SERVED_ESTIMATED_BONES: [(f32, f32); 9] = [
    (0.0198, 0.0227),
    (0.0279, 0.0248),
    (0.0324, 0.0264),
    (0.0370, 0.0295),
    (0.0422, 0.0351),
    (0.0475, 0.0389),
    (0.0526, 0.0427),
    (0.0635, 0.0466),
    (0.0886, 0.0571),
];

/// [`ErrorMap::SERVED`]'s knots for given or calibrated bones.
const SERVED_GIVEN_BONES: [(f32, f32); 9] = [
    (0.0140, 0.0224),
    (0.0198, 0.0265),
    (0.0274, 0.0277),
    (0.0326, 0.0299),
    (0.0381, 0.0335),
    (0.0448, 0.0369),
    (0.0525, 0.0435),
    (0.0629, 0.0485),
    (0.0853, 0.0584),
];

/// The expected error of a geometric elbow on `ring`.
pub fn geometric_error(ring: &Circle, bone_doubt_m: f32) -> f32 {
    GEOMETRIC_ERROR_PER_RADIUS * ring.radius + bone_doubt_m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_is_one_knot_a_decile_and_monotone() {
        // Observed rises with raw, except one decile that falls: it is pooled with its
        // neighbour, so the map never reads a larger raw doubt as a smaller error.
        let pairs: Vec<(f64, f64)> = (0..100)
            .map(|i| {
                let raw = f64::from(i) * 0.001;
                let observed = if (50..60).contains(&i) {
                    0.0
                } else {
                    raw * 2.0
                };
                (raw, observed)
            })
            .collect();
        let knots = ErrorMap::fit(&pairs);
        assert!(knots.len() < 10, "{knots:?}");
        assert!(knots.windows(2).all(|w| w[0].0 < w[1].0 && w[0].1 < w[1].1));
        assert!((knots[0].1 - 0.009).abs() < 1e-9, "{knots:?}");
        assert!(ErrorMap::fit(&pairs[..9]).is_empty());
    }

    #[test]
    fn the_served_map_is_monotone_and_never_below_its_first_knot() {
        for knots in [SERVED_ESTIMATED_BONES, SERVED_GIVEN_BONES] {
            assert!(knots
                .windows(2)
                .all(|w| w[0].0 < w[1].0 && w[0].1 <= w[1].1));
        }
        let m = ErrorMap::SERVED;
        let mut last = (0.0, 0.0);
        for i in 0..400 {
            let raw = i as f32 * 0.001;
            let (e, g) = (m.apply(raw, false), m.apply(raw, true));
            assert!(e >= last.0 && g >= last.1, "{raw}");
            last = (e, g);
        }
        assert!(m.apply(0.0, false) >= SERVED_ESTIMATED_BONES[0].1);
        // The margin only widens the fitted figure, never shrinks it.
        for i in 0..400 {
            let raw = i as f32 * 0.001;
            for given in [false, true] {
                let (fitted, served) = (ErrorMap::FITTED.apply(raw, given), m.apply(raw, given));
                assert!((served - OUT_OF_DISTRIBUTION_MARGIN * fitted).abs() < 1e-6);
                assert!(served >= fitted, "{raw}");
            }
        }
    }
}
