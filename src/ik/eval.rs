//! Evaluation of occlusion fill on the hold-out sets written by `tools/ik_data.py`.
//!
//! An evaluated frame is one where an elbow is occluded (visibility below the threshold)
//! while its shoulder and wrist are visible; every method is scored on the same frames.
//! Single-frame methods see only that frame. Sequence methods also see the sequence's
//! earlier frames, and are scored only from the first frame that has a confident
//! predecessor, so that every sequence method has history.

use serde::Deserialize;

use super::bones::ArmBones;
use super::fill::{fill_with, mlp_rows, ErrorMap, FillBones, FillMethod, Frame, MlpRow, Observed};
use super::geometric::{extend_forearm, solve_elbow};
use super::history::ArmHistory;
use super::mlp::{thesis_features, History, Prediction, POSEBRIDGE_OUTPUTS};
use super::Point;
use crate::pose::topology::Side;

/// One hold-out set.
#[derive(Clone, Debug, Deserialize)]
pub struct Dataset {
    pub joints: Vec<String>,
    pub fps: u32,
    pub sequences: Vec<Sequence>,
}

/// One sequence: per frame, per joint (`Dataset::joints` order).
#[derive(Clone, Debug, Deserialize)]
pub struct Sequence {
    pub motion: String,
    pub bones: TrueBones,
    pub truth: Vec<Vec<[f32; 3]>>,
    pub observed: Vec<Vec<[f32; 3]>>,
    pub visibility: Vec<Vec<f32>>,
}

/// The subject's true lengths.
#[derive(Clone, Debug, Deserialize)]
pub struct TrueBones {
    pub upper_arm: f32,
    pub forearm: f32,
    pub shoulder_width: f32,
}

/// Joint indices in the data set, per side: shoulder, elbow, wrist.
const ARMS: [[usize; 3]; 2] = [[0, 2, 4], [1, 3, 5]];

/// Errors of one method, in millimetres.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Score {
    pub frames: usize,
    pub mean_mm: f64,
    pub p95_mm: f64,
}

fn score(mut errors: Vec<f64>) -> Score {
    if errors.is_empty() {
        return Score::default();
    }
    errors.sort_by(f64::total_cmp);
    let n = errors.len();
    Score {
        frames: n,
        mean_mm: errors.iter().sum::<f64>() / n as f64 * 1e3,
        p95_mm: errors[((n as f64 * 0.95) as usize).min(n - 1)] * 1e3,
    }
}

fn p(v: &[f32; 3]) -> Point {
    Point::new(v[0], v[1], v[2])
}

/// One decile of a fill's expected error: its mean, and the mean observed error.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Decile {
    pub frames: usize,
    pub expected_mm: f64,
    pub observed_mm: f64,
}

/// Predicted against observed error, by decile of the prediction.
pub fn reliability(pairs: &[(f64, f64)]) -> Vec<Decile> {
    let mut v = pairs.to_vec();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let n = v.len();
    (0..10)
        .map(|k| &v[k * n / 10..(k + 1) * n / 10])
        .filter(|d| !d.is_empty())
        .map(|d| Decile {
            frames: d.len(),
            expected_mm: d.iter().map(|p| p.0).sum::<f64>() / d.len() as f64 * 1e3,
            observed_mm: d.iter().map(|p| p.1).sum::<f64>() / d.len() as f64 * 1e3,
        })
        .collect()
}

/// The served fills' expected errors against their errors (metres), per fill.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Calibration {
    /// `POST /v1/keypoints` without bones.
    pub single_default: Vec<(f64, f64)>,
    /// `POST /v1/keypoints` with the true bones.
    pub single_default_known_bones: Vec<(f64, f64)>,
    /// A stream.
    pub sequence_default: Vec<(f64, f64)>,
}

/// Every method's elbow error on a data set.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Report {
    /// The occluded detection passed on as it is (what happens without fill).
    pub single_detected: Score,
    /// Halfway between the shoulder and the wrist.
    pub single_midpoint: Score,
    /// The served fill (`ik.method = "mlp"`): the network drawn toward the geometric
    /// solution by its doubt ([`super::fill::blend`]), bones from proportions.
    pub single_default: Score,
    /// The same with the true bones in the request.
    pub single_default_known_bones: Score,
    /// The network alone, given the true bones.
    pub single_mlp_posebridge_known_bones: Score,
    pub single_geometric_known_bones: Score,
    pub single_geometric_estimated_bones: Score,
    pub single_mlp_thesis: Score,
    pub single_mlp_posebridge: Score,
    /// posebridge's MLP as the swivel hint, bones from shoulder-width proportions.
    pub single_mlp_on_circle_estimated_bones: Score,
    pub single_mlp_on_circle_known_bones: Score,
    pub sequence_detected: Score,
    pub sequence_hold_last: Score,
    pub sequence_geometric_known_bones: Score,
    pub sequence_geometric_estimated_bones: Score,
    /// posebridge's MLP as the swivel hint, bones calibrated over the sequence.
    pub sequence_mlp_on_circle_calibrated_bones: Score,
    /// The sequence model (also given the arm's history: the last confident elbow and
    /// wrist, the detector's offset at the occlusion's start, the calibrated bones, the
    /// age), or the single-frame model where there is no usable history, as in a stream.
    pub sequence_mlp_seq: Score,
    /// The sequence model as the swivel hint, bones calibrated over the sequence.
    pub sequence_mlp_seq_on_circle_calibrated_bones: Score,
    /// What a stream serves: `sequence_mlp_seq` drawn toward the calibrated bones'
    /// circle by its doubt.
    pub sequence_default: Score,
    /// Wrist occluded, shoulder and elbow visible: the occluded detection passed on.
    pub wrist_detected: Score,
    /// One forearm (shoulder-width proportions) along the upper arm.
    pub wrist_single_extend_upper_arm: Score,
    /// The detection pulled onto the forearm sphere around the elbow (its direction kept).
    pub wrist_single_project_detection: Score,
    /// Sequence: the last confident wrist.
    pub wrist_sequence_hold_last: Score,
    /// Sequence: one calibrated forearm along the last confident forearm direction.
    pub wrist_sequence_extend_last_forearm: Score,
}

/// A regressor: `n` feature rows back to back in, `n` rows of 3 out.
pub type Regressor<'a> = &'a mut dyn FnMut(&[f32]) -> Vec<f32>;

/// One evaluated frame of one arm.
struct Case {
    side: Side,
    frame: Frame,
    s: Point,
    w: Point,
    truth: Point,
    proportions: ArmBones,
    known: ArmBones,
    /// Calibrated bones, when the frame has sequence history.
    calibrated: Option<ArmBones>,
    thesis: [f32; 6],
    /// The single-frame model's row, as the service builds it.
    single: MlpRow,
    /// The same, with the true bones given.
    single_known: MlpRow,
    /// In a stream: the sequence model's row where the frame has a usable history, else
    /// the single-frame model's; both given the calibrated bones, as the session does.
    stream: Option<MlpRow>,
}

/// A data-set frame as the service sees it: the eight arm and hip joints at their
/// BlazePose indices.
pub(crate) fn as_frame(data: &Dataset, obs: &[[f32; 3]], vis: &[f32]) -> Frame {
    let mut frame: Frame = [None; crate::pose::topology::BODY_LANDMARKS];
    for (j, name) in data.joints.iter().enumerate() {
        if let Some(i) = crate::pose::topology::index_of(name) {
            frame[i] = Some(Observed {
                position: p(&obs[j]),
                visibility: vis[j],
            });
        }
    }
    frame
}

/// Scores every method at visibility `threshold`; the MLP methods need their models.
/// The served fills' expected errors are [`ErrorMap::SERVED`]'s.
pub fn evaluate(
    data: &Dataset,
    threshold: f32,
    thesis: Regressor,
    ours: Regressor,
    sequence: Regressor,
) -> (Report, Calibration) {
    evaluate_with(data, threshold, &ErrorMap::SERVED, thesis, ours, sequence)
}

/// [`evaluate`] with the served fills' expected errors mapped by `errors`
/// ([`ErrorMap::IDENTITY`]: the raw values the served map is fitted on).
pub fn evaluate_with(
    data: &Dataset,
    threshold: f32,
    errors: &ErrorMap,
    thesis: Regressor,
    ours: Regressor,
    sequence: Regressor,
) -> (Report, Calibration) {
    let mut e: [Vec<f64>; 6] = Default::default();
    let mut wrists: [Vec<f64>; 5] = Default::default();
    let mut cases = Vec::new();
    for seq in &data.sequences {
        let known = ArmBones {
            upper_arm: seq.bones.upper_arm,
            forearm: seq.bones.forearm,
        };
        for (side, [si, ei, wi]) in [(Side::Left, ARMS[0]), (Side::Right, ARMS[1])] {
            let mut history = ArmHistory::new(60);
            // The last estimate of the elbow relative to the shoulder, per bone source.
            let mut last_known: Option<Point> = None;
            let mut last_estimated: Option<Point> = None;
            let mut last_confident: Option<Point> = None;
            // The last confident wrist, and forearm direction.
            let mut last_wrist: Option<(Point, Point)> = None;
            for f in 0..seq.truth.len() {
                let (vis, obs) = (&seq.visibility[f], &seq.observed[f]);
                let (s, el, w) = (p(&obs[si]), p(&obs[ei]), p(&obs[wi]));
                let confident = |j: usize| vis[j] >= threshold;
                let frame = as_frame(data, obs, vis);
                let seq_history =
                    history.observe(&frame, side, threshold, f as f64 / data.fps.max(1) as f64);
                // The network row the service would build for this arm, alone or with the
                // stream's history, with or without bones.
                let row = |h: Option<History>, bones: Option<ArmBones>| {
                    let (mut both, mut given) = ([None, None], [None, None]);
                    both[side as usize] = h;
                    given[side as usize] = bones;
                    mlp_rows(&frame, threshold, FillMethod::Mlp, &both, given)
                        .into_iter()
                        .find(|r| r.arm.side == side)
                };
                if confident(si) && confident(ei) && confident(wi) {
                    last_known = Some(el - s);
                    last_estimated = Some(el - s);
                    last_confident = Some(el);
                    last_wrist = Some((w, w - el));
                    continue;
                }
                if confident(si) && confident(ei) && !confident(wi) {
                    let truth = p(&seq.truth[f][wi]);
                    let err = |x: Point| (x - truth).norm() as f64;
                    let width = (p(&obs[0]) - p(&obs[1])).norm();
                    let proportions = ArmBones::from_shoulder_width(width).unwrap_or(known);
                    if let (Some(x), Some(y)) = (
                        extend_forearm(&el, &(el - s), proportions.forearm),
                        extend_forearm(&el, &(w - el), proportions.forearm),
                    ) {
                        wrists[0].push(err(w));
                        wrists[1].push(err(x));
                        wrists[4].push(err(y));
                    }
                    if let Some((held, direction)) = last_wrist {
                        let forearm = history.bones().unwrap_or(proportions).forearm;
                        if let Some(x) = extend_forearm(&el, &direction, forearm) {
                            wrists[2].push(err(held));
                            wrists[3].push(err(x));
                        }
                    }
                    continue;
                }
                if !(confident(si) && confident(wi)) || confident(ei) {
                    continue;
                }
                let truth = p(&seq.truth[f][ei]);
                let err = |x: Point| (x - truth).norm() as f64;
                let width = (p(&obs[0]) - p(&obs[1])).norm();
                let proportions = ArmBones::from_shoulder_width(width).unwrap_or(known);
                // Single frame: the low-confidence detection is the swivel hint.
                let (Some(a), Some(b)) = (
                    solve_elbow(&s, &w, &known, &el),
                    solve_elbow(&s, &w, &proportions, &el),
                ) else {
                    continue;
                };
                e[0].push(err(el));
                e[1].push(err(a.elbow));
                e[2].push(err(b.elbow));
                // The hold-outs' shoulder widths are all plausible, so every case has one.
                let (Some(single), Some(single_known)) = (row(None, None), row(None, Some(known)))
                else {
                    continue;
                };
                let mut case = Case {
                    side,
                    frame,
                    s,
                    w,
                    truth,
                    proportions,
                    known,
                    calibrated: None,
                    thesis: thesis_features(&s, &w),
                    single,
                    single_known,
                    stream: None,
                };
                // Sequence: the previous estimate (relative to the shoulder) is the hint.
                if let (Some(prev_k), Some(prev_e), Some(held)) =
                    (last_known, last_estimated, last_confident)
                {
                    let estimated = history.bones().unwrap_or(proportions);
                    if let (Some(a), Some(b)) = (
                        solve_elbow(&s, &w, &known, &(s + prev_k)),
                        solve_elbow(&s, &w, &estimated, &(s + prev_e)),
                    ) {
                        e[3].push(err(el));
                        e[4].push(err(held));
                        e[5].push(err(a.elbow));
                        last_known = Some(a.elbow - s);
                        last_estimated = Some(b.elbow - s);
                        case.calibrated = Some(estimated);
                        let calibrated = history.bones();
                        case.stream = seq_history
                            .and_then(|h| row(Some(h), calibrated))
                            .or_else(|| row(None, calibrated));
                        cases.push((case, Some(err(b.elbow))));
                        continue;
                    }
                }
                cases.push((case, None));
            }
        }
    }
    // Pass 2: each network runs once over every case, batched.
    let thesis_out = thesis(&cases.iter().flat_map(|(c, _)| c.thesis).collect::<Vec<_>>());
    let stream_rows = || cases.iter().filter_map(|(c, _)| c.stream);
    let (frame_rows, seq_rows): (Vec<MlpRow>, Vec<MlpRow>) =
        stream_rows().partition(|r| matches!(r.input, super::fill::MlpInput::Frame(_)));
    let run =
        |net: Regressor, rows: &mut dyn Iterator<Item = &MlpRow>| -> Vec<Option<Prediction>> {
            let rows: Vec<&MlpRow> = rows.collect();
            let input: Vec<f32> = rows
                .iter()
                .flat_map(|r| r.input.values().to_vec())
                .collect();
            let out = if input.is_empty() {
                Vec::new()
            } else {
                net(&input)
            };
            let n = POSEBRIDGE_OUTPUTS;
            rows.iter()
                .enumerate()
                .map(|(i, r)| out.get(i * n..(i + 1) * n).and_then(|o| r.prediction(o)))
                .collect()
        };
    let mut ours_out = run(
        ours,
        &mut cases
            .iter()
            .flat_map(|(c, _)| [&c.single, &c.single_known])
            .chain(frame_rows.iter()),
    )
    .into_iter();
    let mut seq_out = run(sequence, &mut seq_rows.iter()).into_iter();
    let (single_out, mut stream_frame_out): (Vec<_>, _) =
        (ours_out.by_ref().take(cases.len() * 2).collect(), ours_out);
    let (mut seq_raw, mut seq_circle, mut seq_default) = (Vec::new(), Vec::new(), Vec::new());
    let mut m: [Vec<f64>; 9] = Default::default();
    let mut calibration = Calibration::default();
    for (i, (c, seq_geometric_estimated)) in cases.iter().enumerate() {
        let err = |x: Point| (x - c.truth).norm() as f64;
        // The served fill of this frame, as `Engine::fill_frame` does it.
        let served = |prediction: Prediction, bones: FillBones| {
            let joints = fill_with(
                &c.frame,
                threshold,
                FillMethod::Mlp,
                [bones; 2],
                &[(c.side, prediction)],
                errors,
            );
            let name = crate::pose::topology::LANDMARK_NAMES[c.side.arm()[1]];
            joints
                .into_iter()
                .find(|j| j.name == name)
                .and_then(|j| Some((Point::new(j.x, j.y, j.z), j.expected_error_m? as f64)))
        };
        let t = &thesis_out[i * 3..i * 3 + 3];
        m[0].push(err(Point::new(t[0], t[1], t[2])));
        let fallback = Prediction {
            elbow: c.s,
            expected_error_m: 0.0,
        };
        let raw = single_out[2 * i].unwrap_or(fallback);
        let raw_known = single_out[2 * i + 1].unwrap_or(fallback);
        m[1].push(err(raw.elbow));
        m[6].push(err(raw_known.elbow));
        m[8].push(err((c.s + c.w) / 2.0));
        let estimated = FillBones {
            bones: c.proportions,
            given: false,
        };
        if let Some((x, e)) = served(raw, estimated) {
            m[7].push(err(x));
            calibration.single_default.push((e, err(x)));
        }
        if let Some((x, e)) = served(
            raw_known,
            FillBones {
                bones: c.known,
                given: true,
            },
        ) {
            calibration.single_default_known_bones.push((e, err(x)));
        }
        if let (Some(a), Some(b)) = (
            solve_elbow(&c.s, &c.w, &c.proportions, &raw.elbow),
            solve_elbow(&c.s, &c.w, &c.known, &raw_known.elbow),
        ) {
            m[2].push(err(a.elbow));
            m[3].push(err(b.elbow));
        }
        if let Some(bones) = c.calibrated {
            // As in a stream: the sequence model where the arm has a usable history.
            let predicted = match c.stream.map(|r| r.input) {
                Some(super::fill::MlpInput::Sequence(_)) => seq_out.next().flatten(),
                Some(super::fill::MlpInput::Frame(_)) => stream_frame_out.next().flatten(),
                None => None,
            }
            .unwrap_or(raw);
            seq_raw.push(err(predicted.elbow));
            if let Some(a) = solve_elbow(&c.s, &c.w, &bones, &predicted.elbow) {
                seq_circle.push(err(a.elbow));
            }
            if let Some((x, e)) = served(predicted, FillBones { bones, given: true }) {
                seq_default.push(err(x));
                calibration.sequence_default.push((e, err(x)));
            }
        }
        if let (Some(bones), Some(geo)) = (c.calibrated, seq_geometric_estimated) {
            m[4].push(*geo);
            if let Some(a) = solve_elbow(&c.s, &c.w, &bones, &raw.elbow) {
                m[5].push(err(a.elbow));
            }
        }
    }
    let known_default = calibration
        .single_default_known_bones
        .iter()
        .map(|p| p.1)
        .collect();
    let [d, gk, ge, sd, hold, sgk] = e;
    let [wd, wu, wh, wl, wp] = wrists;
    let [mt, mo, moe, mok, sge, smc, mkb, def, mid] = m;
    let report = Report {
        single_detected: score(d),
        single_midpoint: score(mid),
        single_default: score(def),
        single_default_known_bones: score(known_default),
        single_mlp_posebridge_known_bones: score(mkb),
        single_geometric_known_bones: score(gk),
        single_geometric_estimated_bones: score(ge),
        single_mlp_thesis: score(mt),
        single_mlp_posebridge: score(mo),
        single_mlp_on_circle_estimated_bones: score(moe),
        single_mlp_on_circle_known_bones: score(mok),
        sequence_detected: score(sd),
        sequence_hold_last: score(hold),
        sequence_geometric_known_bones: score(sgk),
        sequence_geometric_estimated_bones: score(sge),
        sequence_mlp_on_circle_calibrated_bones: score(smc),
        sequence_mlp_seq: score(seq_raw),
        sequence_mlp_seq_on_circle_calibrated_bones: score(seq_circle),
        sequence_default: score(seq_default),
        wrist_detected: score(wd),
        wrist_single_extend_upper_arm: score(wu),
        wrist_single_project_detection: score(wp),
        wrist_sequence_hold_last: score(wh),
        wrist_sequence_extend_last_forearm: score(wl),
    };
    (report, calibration)
}
