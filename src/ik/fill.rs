//! Filling occluded arm joints in one frame of 3D keypoints.
//!
//! Per arm: an elbow below the visibility threshold, with its shoulder and wrist above it,
//! is filled (geometric, MLP, or the MLP's prediction placed on the two-bone circle);
//! anything else below the threshold is held (returned unchanged, marked
//! `held`, so the governor holds the robot joints it drives). Confident joints pass as
//! `detected`. An occluded wrist with a visible shoulder and elbow keeps its detected
//! direction from the elbow at one forearm length. The MLPs run outside this function
//! (through their batchers): callers take [`mlp_rows`], run them, decode each output with
//! [`MlpRow::prediction`], and pass the predicted elbows in.

use serde::{Deserialize, Serialize};

use super::bones::ArmBones;
pub use super::expected_error::{
    blend, geometric_error, Anchor, ErrorMap, BONE_DOUBT_ESTIMATED_M, BONE_DOUBT_GIVEN_M,
    GEOMETRIC_ERROR_PER_RADIUS, WRIST_ERROR_PER_FOREARM,
};
use super::geometric::{circle, extend_forearm, solve_elbow};
pub use super::joint::{Joint, JointSource};
use super::mlp::{
    posebridge_elbow, posebridge_features, sequence_features, ArmContext, History, Prediction,
    POSEBRIDGE_INPUTS, SEQUENCE_INPUTS,
};
use super::Point;
use crate::pose::topology::{Side, BODY_LANDMARKS, LANDMARK_NAMES};

/// How occluded elbows are filled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum FillMethod {
    /// Two-bone IK, swivel from the low-confidence detection.
    Geometric,
    /// posebridge's MLPs (the sequence model in streams), drawn toward the geometric
    /// solution on the bones' circle as far as the network expects to be wrong ([`blend`]).
    #[default]
    Mlp,
    /// The MLP's elbow as the swivel hint of two-bone IK: the person's bone lengths hold
    /// exactly (more accurate than `mlp` only when the bones are given).
    MlpOnCircle,
}

/// One observed keypoint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observed {
    pub position: Point,
    pub visibility: f32,
}

/// A frame of keypoints by BlazePose index; `None` where the client sent nothing.
pub type Frame = [Option<Observed>; BODY_LANDMARKS];

/// Mean adult bones (ANSUR 1988, pooled), when nothing better is known.
pub const MEAN_BONES: ArmBones = ArmBones {
    upper_arm: 0.319,
    forearm: 0.255,
};

/// An arm's shoulder, elbow and wrist, the other shoulder, and its own hip then the other.
fn arm(side: Side) -> ([usize; 3], usize, [usize; 2]) {
    let other = side.other();
    (side.arm(), other.arm()[0], [side.hip(), other.hip()])
}

fn confident(frame: &Frame, i: usize, threshold: f32) -> Option<Point> {
    frame[i]
        .filter(|o| o.visibility >= threshold)
        .map(|o| o.position)
}

/// Which network a row is for, and its input.
#[derive(Clone, Copy, Debug)]
pub enum MlpInput {
    /// `ik_mlp_posebridge`, from this frame alone.
    Frame([f32; POSEBRIDGE_INPUTS]),
    /// `ik_mlp_posebridge_seq`, from this frame and the stream's history of the arm.
    Sequence([f32; SEQUENCE_INPUTS]),
}

impl MlpInput {
    /// The row's values, as the network reads them.
    pub fn values(&self) -> &[f32] {
        match self {
            MlpInput::Frame(x) => x,
            MlpInput::Sequence(x) => x,
        }
    }
}

/// One arm's elbow to be predicted by a network.
#[derive(Clone, Copy, Debug)]
pub struct MlpRow {
    pub arm: ArmContext,
    pub input: MlpInput,
}

impl MlpRow {
    /// The predicted elbow and its expected error from the network's output; `None` if
    /// the output is malformed or not finite.
    pub fn prediction(&self, output: &[f32]) -> Option<Prediction> {
        posebridge_elbow(&self.arm, output)
    }
}

/// The network input of each arm whose elbow is to be filled by a network: the sequence
/// model where `history` has the arm's history (streams), the single-frame one otherwise;
/// `given` the bones a client gave (streams: the calibrated ones), which are inputs.
/// None for `FillMethod::Geometric`, or for an arm whose shoulder width is implausible
/// (that arm is filled geometrically).
pub fn mlp_rows(
    frame: &Frame,
    threshold: f32,
    method: FillMethod,
    history: &[Option<History>; 2],
    given: [Option<ArmBones>; 2],
) -> Vec<MlpRow> {
    if method == FillMethod::Geometric {
        return Vec::new();
    }
    let mut rows = Vec::new();
    for (k, side) in Side::BOTH.into_iter().enumerate() {
        let ([s, e, w], other, [own_hip, other_hip]) = arm(side);
        let (Some(shoulder), Some(wrist)) = (
            confident(frame, s, threshold),
            confident(frame, w, threshold),
        ) else {
            continue;
        };
        if confident(frame, e, threshold).is_some() {
            continue;
        }
        let (Some(other_shoulder), Some(own_hip), Some(other_hip)) = (
            frame[other].map(|o| o.position),
            frame[own_hip].map(|o| o.position),
            frame[other_hip].map(|o| o.position),
        ) else {
            continue;
        };
        let detected = frame[e].unwrap_or(Observed {
            position: (shoulder + wrist) / 2.0,
            visibility: 0.0,
        });
        let arm = ArmContext {
            side,
            shoulder,
            wrist,
            other_shoulder,
            own_hip,
            other_hip,
            elbow: detected.position,
            elbow_visibility: detected.visibility,
            given: given[k].filter(ArmBones::is_plausible),
        };
        let input = match &history[k] {
            Some(h) => sequence_features(&arm, h).map(MlpInput::Sequence),
            None => posebridge_features(&arm).map(MlpInput::Frame),
        };
        if let Some(input) = input {
            rows.push(MlpRow { arm, input });
        }
    }
    rows
}

/// The bones to use for one arm: given, else proportions of shoulder width, else the mean.
pub fn arm_bones(frame: &Frame, threshold: f32, given: Option<ArmBones>) -> ArmBones {
    if let Some(b) = given.filter(ArmBones::is_plausible) {
        return b;
    }
    match (
        confident(frame, Side::Left.arm()[0], threshold),
        confident(frame, Side::Right.arm()[0], threshold),
    ) {
        (Some(l), Some(r)) => ArmBones::from_shoulder_width((l - r).norm()).unwrap_or(MEAN_BONES),
        _ => MEAN_BONES,
    }
}

/// One arm's bones for the fill, and whether the client (or a stream's calibration) gave
/// them, which decides how far they are trusted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FillBones {
    pub bones: ArmBones,
    pub given: bool,
}

impl FillBones {
    /// [`arm_bones`], remembering whether they were given.
    pub fn of(frame: &Frame, threshold: f32, given: Option<ArmBones>) -> Self {
        Self {
            bones: arm_bones(frame, threshold, given),
            given: given.is_some_and(|b| b.is_plausible()),
        }
    }

    fn doubt_m(&self) -> f32 {
        if self.given {
            BONE_DOUBT_GIVEN_M
        } else {
            BONE_DOUBT_ESTIMATED_M
        }
    }
}

/// Fills one frame. `bones[0]`/`bones[1]` are the left/right arms' lengths; `mlp` holds
/// the networks' predictions for the arms [`mlp_rows`] asked for. A blended elbow's
/// `expected_error_m` is calibrated by [`ErrorMap::SERVED`].
pub fn fill(
    frame: &Frame,
    threshold: f32,
    method: FillMethod,
    bones: [FillBones; 2],
    mlp: &[(Side, Prediction)],
) -> Vec<Joint> {
    fill_with(frame, threshold, method, bones, mlp, &ErrorMap::SERVED)
}

/// [`fill`] with a blended elbow's expected error mapped by `errors` (the evaluation fits
/// the served map on [`ErrorMap::IDENTITY`]'s raw values).
pub fn fill_with(
    frame: &Frame,
    threshold: f32,
    method: FillMethod,
    bones: [FillBones; 2],
    mlp: &[(Side, Prediction)],
    errors: &ErrorMap,
) -> Vec<Joint> {
    let mut out: Vec<Option<Joint>> = frame
        .iter()
        .zip(LANDMARK_NAMES)
        .map(|(o, name)| {
            o.map(|o| Joint {
                name,
                x: o.position.x,
                y: o.position.y,
                z: o.position.z,
                visibility: o.visibility,
                source: if o.visibility >= threshold {
                    JointSource::Detected
                } else {
                    JointSource::Held
                },
                confidence: None,
                clamped: false,
                expected_error_m: None,
                side_swapped: false,
            })
        })
        .collect();
    let mut set =
        |i: usize, p: Point, source: JointSource, confidence: f32, error: f32, clamped| {
            out[i] = Some(Joint {
                name: LANDMARK_NAMES[i],
                x: p.x,
                y: p.y,
                z: p.z,
                visibility: frame[i].map_or(0.0, |o| o.visibility),
                source,
                confidence: Some(confidence.clamp(0.0, 1.0)),
                clamped,
                expected_error_m: Some(error),
                side_swapped: false,
            });
        };
    for (k, side) in Side::BOTH.into_iter().enumerate() {
        let ([s, e, w], _, _) = arm(side);
        let (b, doubt) = (bones[k].bones, bones[k].doubt_m());
        let (cs, ce, cw) = (
            confident(frame, s, threshold),
            confident(frame, e, threshold),
            confident(frame, w, threshold),
        );
        match (cs, ce, cw) {
            (Some(shoulder), None, Some(wrist)) => {
                let vis = frame[s]
                    .map_or(0.0, |o| o.visibility)
                    .min(frame[w].map_or(0.0, |o| o.visibility));
                let predicted = mlp.iter().find(|(sd, _)| *sd == side).map(|(_, p)| *p);
                let detection = frame[e].map(|o| o.position);
                let detected = detection.unwrap_or((shoulder + wrist) / 2.0 + Point::y() * 0.1);
                let Some(ring) = circle(&shoulder, &wrist, &b) else {
                    continue; // the wrist on the shoulder: nothing to solve, the elbow is held
                };
                let anchor = Anchor::of(&shoulder, &wrist, &b, detection.as_ref(), doubt);
                match (method, predicted, anchor) {
                    (FillMethod::Mlp, Some(p), Some(anchor)) => {
                        let p = blend(&p, &anchor);
                        let clamped = ring.radius == 0.0;
                        let e_m = errors.apply(p.expected_error_m, bones[k].given);
                        set(e, p.elbow, JointSource::IkMlp, 0.6 * vis, e_m, clamped)
                    }
                    (FillMethod::MlpOnCircle, Some(p), _) => {
                        if let Some(sol) = solve_elbow(&shoulder, &wrist, &b, &p.elbow) {
                            let c = if sol.reachable { 0.7 } else { 0.35 };
                            let e_m = p.expected_error_m.max(doubt);
                            set(
                                e,
                                sol.elbow,
                                JointSource::IkMlp,
                                c * vis,
                                e_m,
                                !sol.reachable,
                            );
                        }
                    }
                    // Geometric, or the network had no row for this arm.
                    _ => {
                        if let Some(sol) = solve_elbow(&shoulder, &wrist, &b, &detected) {
                            let c = if sol.reachable { 0.5 } else { 0.25 };
                            let e_m = geometric_error(&ring, doubt);
                            let source = JointSource::IkGeometric;
                            set(e, sol.elbow, source, c * vis, e_m, !sol.reachable);
                        }
                    }
                }
            }
            (Some(_), Some(elbow), None) => {
                // Keep the detection's direction from the elbow and fix its length: the only
                // wrist fill that beat the raw detection in docs/ik.md. With no detection at
                // all nothing is invented (extending the upper arm was worse than nothing).
                if let Some(detected) = frame[w] {
                    let vis = frame[s]
                        .map_or(0.0, |o| o.visibility)
                        .min(frame[e].map_or(0.0, |o| o.visibility));
                    if let Some(wrist) =
                        extend_forearm(&elbow, &(detected.position - elbow), b.forearm)
                    {
                        let e_m = WRIST_ERROR_PER_FOREARM * b.forearm;
                        set(w, wrist, JointSource::IkGeometric, 0.3 * vis, e_m, false);
                    }
                }
            }
            _ => {}
        }
    }
    out.into_iter().flatten().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(elbow_vis: f32, wrist_vis: f32) -> Frame {
        let mut f: Frame = [None; BODY_LANDMARKS];
        let mut put = |i: usize, x: f32, y: f32, z: f32, v: f32| {
            f[i] = Some(Observed {
                position: Point::new(x, y, z),
                visibility: v,
            })
        };
        put(11, 0.2, -0.5, 0.0, 0.99);
        put(12, -0.2, -0.5, 0.0, 0.99);
        put(23, 0.1, 0.0, 0.0, 0.99);
        put(24, -0.1, 0.0, 0.0, 0.99);
        put(13, 0.25, -0.2, -0.05, elbow_vis);
        put(15, 0.3, 0.05, -0.1, wrist_vis);
        f
    }

    #[test]
    fn an_occluded_elbow_is_filled_on_the_circle_and_keeps_the_bones() {
        let f = frame(0.1, 0.95);
        let bones = arm_bones(&f, 0.5, None);
        let b = FillBones {
            bones,
            given: false,
        };
        let joints = fill(&f, 0.5, FillMethod::Geometric, [b, b], &[]);
        let elbow = joints.iter().find(|j| j.name == "left_elbow").unwrap();
        assert_eq!(elbow.source, JointSource::IkGeometric);
        let e = Point::new(elbow.x, elbow.y, elbow.z);
        assert!(((e - Point::new(0.2, -0.5, 0.0)).norm() - bones.upper_arm).abs() < 1e-4);
        assert!(elbow.confidence.unwrap() > 0.0);
        assert_eq!(
            joints
                .iter()
                .find(|j| j.name == "left_shoulder")
                .unwrap()
                .source,
            JointSource::Detected
        );
    }

    #[test]
    fn every_filled_joint_carries_its_expected_error_and_the_network_yields_to_doubt() {
        let f = frame(0.1, 0.95);
        let b = FillBones {
            bones: arm_bones(&f, 0.5, None),
            given: false,
        };
        let (shoulder, wrist) = (Point::new(0.2, -0.5, 0.0), Point::new(0.3, 0.05, -0.1));
        let ring = circle(&shoulder, &wrist, &b.bones).unwrap();
        let off_circle = ring.centre + Point::new(0.0, 0.0, -0.2);
        let elbow_for = |expected_error_m: f32| {
            let p = Prediction {
                elbow: off_circle,
                expected_error_m,
            };
            let joints = fill(&f, 0.5, FillMethod::Mlp, [b, b], &[(Side::Left, p)]);
            let j = joints.iter().find(|j| j.name == "left_elbow").unwrap();
            assert!(joints
                .iter()
                .filter(|j| j.source == JointSource::Detected)
                .all(|j| j.expected_error_m.is_none()));
            (Point::new(j.x, j.y, j.z), j.expected_error_m.unwrap())
        };
        // A sure network keeps (nearly) its elbow; a doubting one falls back to the
        // geometric solution (the circle, the swivel from the detection).
        let (sure, sure_error) = elbow_for(0.001);
        assert!((sure - off_circle).norm() < 1e-3, "{sure:?}");
        let (doubt, doubt_error) = elbow_for(10.0);
        let detection = Point::new(0.25, -0.2, -0.05);
        let anchor = Anchor::of(
            &shoulder,
            &wrist,
            &b.bones,
            Some(&detection),
            BONE_DOUBT_ESTIMATED_M,
        );
        let anchor = anchor.unwrap();
        assert!((doubt - anchor.elbow).norm() < 1e-2, "{doubt:?}");
        assert!(sure_error < doubt_error);
        // Far apart, the raw error grows with the disagreement; the served one is mapped.
        let raw = blend(
            &Prediction {
                elbow: off_circle,
                expected_error_m: 10.0,
            },
            &anchor,
        );
        let served = ErrorMap::SERVED.apply(raw.expected_error_m, false);
        assert!((doubt_error - served).abs() < 1e-6);
        // Without a detection the swivel is unknown: the anchor is the circle's centre.
        let centre = Anchor::of(&shoulder, &wrist, &b.bones, None, 0.0).unwrap();
        assert_eq!(
            (centre.elbow, centre.expected_error_m),
            (ring.centre, ring.radius)
        );
        // Geometric and wrist fills carry an estimate too.
        let joints = fill(&f, 0.5, FillMethod::Geometric, [b, b], &[]);
        let e = joints.iter().find(|j| j.name == "left_elbow").unwrap();
        assert_eq!(
            e.expected_error_m,
            Some(geometric_error(&ring, BONE_DOUBT_ESTIMATED_M))
        );
        let joints = fill(&frame(0.9, 0.1), 0.5, FillMethod::Mlp, [b, b], &[]);
        let w = joints.iter().find(|j| j.name == "left_wrist").unwrap();
        assert_eq!(
            w.expected_error_m,
            Some(WRIST_ERROR_PER_FOREARM * b.bones.forearm)
        );
    }

    #[test]
    fn mlp_rows_only_for_fillable_elbows_and_wrist_extension_otherwise() {
        assert_eq!(
            mlp_rows(
                &frame(0.1, 0.95),
                0.5,
                FillMethod::MlpOnCircle,
                &[None, None],
                [None, None]
            )
            .len(),
            1
        );
        let none = [None, None];
        assert!(mlp_rows(
            &frame(0.9, 0.95),
            0.5,
            FillMethod::MlpOnCircle,
            &none,
            [None; 2]
        )
        .is_empty());
        assert!(mlp_rows(
            &frame(0.1, 0.95),
            0.5,
            FillMethod::Geometric,
            &none,
            [None; 2]
        )
        .is_empty());
        // With history the arm gets the sequence model's row.
        let history = crate::ik::mlp::History {
            last_elbow: Point::new(0.05, 0.3, 0.0),
            last_wrist: Point::new(0.1, 0.55, -0.1),
            onset: Point::zeros(),
            bones: MEAN_BONES,
            age_s: 0.2,
        };
        let rows = mlp_rows(
            &frame(0.1, 0.95),
            0.5,
            FillMethod::Mlp,
            &[Some(history), None],
            [None; 2],
        );
        assert!(matches!(
            rows[..],
            [MlpRow {
                input: MlpInput::Sequence(_),
                ..
            }]
        ));
        // A shoulder width no body has: no network row, the arm is filled geometrically.
        let mut narrow = frame(0.1, 0.95);
        narrow[12] = narrow[11];
        assert!(mlp_rows(&narrow, 0.5, FillMethod::Mlp, &none, [None; 2]).is_empty());
        let joints = fill(
            &frame(0.9, 0.1),
            0.5,
            FillMethod::MlpOnCircle,
            [FillBones {
                bones: MEAN_BONES,
                given: false,
            }; 2],
            &[],
        );
        assert_eq!(
            joints
                .iter()
                .find(|j| j.name == "left_wrist")
                .unwrap()
                .source,
            JointSource::IkGeometric
        );
        // Elbow and wrist both occluded: nothing to fill from, both held.
        let joints = fill(
            &frame(0.1, 0.1),
            0.5,
            FillMethod::MlpOnCircle,
            [FillBones {
                bones: MEAN_BONES,
                given: false,
            }; 2],
            &[],
        );
        for name in ["left_elbow", "left_wrist"] {
            assert_eq!(
                joints.iter().find(|j| j.name == name).unwrap().source,
                JointSource::Held
            );
        }
    }
}
