//! Evaluation of occlusion fill on the hold-out sets written by `tools/ik_data.py`.
//!
//! An evaluated frame is one where an elbow is occluded (visibility below the threshold)
//! while its shoulder and wrist are visible; every method is scored on the same frames.
//! Single-frame methods see only that frame. Sequence methods also see the sequence's
//! earlier frames, and are scored only from the first frame that has a confident
//! predecessor, so that every sequence method has history.

use serde::Deserialize;

use super::bones::ArmBones;
use super::fill::{mlp_rows, FillMethod, Frame, MlpRow, Observed};
use super::geometric::{extend_forearm, solve_elbow};
use super::history::ArmHistory;
use super::mlp::{thesis_features, History};
use super::Point;
use crate::pose::topology::Side;

/// One hold-out set.
#[derive(Debug, Deserialize)]
pub struct Dataset {
    pub joints: Vec<String>,
    pub fps: u32,
    pub sequences: Vec<Sequence>,
}

/// One sequence: per frame, per joint (`Dataset::joints` order).
#[derive(Debug, Deserialize)]
pub struct Sequence {
    pub motion: String,
    pub bones: TrueBones,
    pub truth: Vec<Vec<[f32; 3]>>,
    pub observed: Vec<Vec<[f32; 3]>>,
    pub visibility: Vec<Vec<f32>>,
}

/// The subject's true lengths.
#[derive(Debug, Deserialize)]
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

/// Every method's elbow error on a data set.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Report {
    /// The occluded detection passed on as it is (what happens without fill).
    pub single_detected: Score,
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
    /// The sequence model's row, when the frame has a usable history.
    seq: Option<MlpRow>,
}

/// A data-set frame as the service sees it: the eight arm and hip joints at their
/// BlazePose indices.
fn as_frame(data: &Dataset, obs: &[[f32; 3]], vis: &[f32]) -> Frame {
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
pub fn evaluate(
    data: &Dataset,
    threshold: f32,
    thesis: Regressor,
    ours: Regressor,
    sequence: Regressor,
) -> Report {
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
                // stream's history.
                let row = |h: Option<History>| {
                    let mut both = [None, None];
                    both[side as usize] = h;
                    mlp_rows(&frame, threshold, FillMethod::Mlp, &both)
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
                let Some(single) = row(None) else {
                    continue;
                };
                let mut case = Case {
                    s,
                    w,
                    truth,
                    proportions,
                    known,
                    calibrated: None,
                    thesis: thesis_features(&s, &w),
                    single,
                    seq: None,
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
                        case.seq = seq_history.and_then(|h| row(Some(h)));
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
    let ours_rows: Vec<f32> = cases
        .iter()
        .flat_map(|(c, _)| c.single.input.values().to_vec())
        .collect();
    let ours_out = ours(&ours_rows);
    let seq_rows: Vec<f32> = cases
        .iter()
        .filter_map(|(c, _)| c.seq)
        .flat_map(|r| r.input.values().to_vec())
        .collect();
    let seq_out = if seq_rows.is_empty() {
        Vec::new()
    } else {
        sequence(&seq_rows)
    };
    let mut seq_index = 0;
    let (mut seq_raw, mut seq_circle) = (Vec::new(), Vec::new());
    let mut m: [Vec<f64>; 6] = Default::default();
    for (i, (c, seq_geometric_estimated)) in cases.iter().enumerate() {
        let err = |x: Point| (x - c.truth).norm() as f64;
        let t = &thesis_out[i * 3..i * 3 + 3];
        m[0].push(err(Point::new(t[0], t[1], t[2])));
        let hint = c.single.elbow(&ours_out[i * 3..i * 3 + 3]).unwrap_or(c.s);
        m[1].push(err(hint));
        if let (Some(a), Some(b)) = (
            solve_elbow(&c.s, &c.w, &c.proportions, &hint),
            solve_elbow(&c.s, &c.w, &c.known, &hint),
        ) {
            m[2].push(err(a.elbow));
            m[3].push(err(b.elbow));
        }
        if let Some(bones) = c.calibrated {
            // As in a stream: the sequence model where the arm has a usable history.
            let predicted = match c.seq {
                Some(row) => {
                    seq_index += 1;
                    row.elbow(&seq_out[(seq_index - 1) * 3..seq_index * 3])
                        .unwrap_or(c.s)
                }
                None => hint,
            };
            seq_raw.push(err(predicted));
            if let Some(a) = solve_elbow(&c.s, &c.w, &bones, &predicted) {
                seq_circle.push(err(a.elbow));
            }
        }
        if let (Some(bones), Some(geo)) = (c.calibrated, seq_geometric_estimated) {
            m[4].push(*geo);
            if let Some(a) = solve_elbow(&c.s, &c.w, &bones, &hint) {
                m[5].push(err(a.elbow));
            }
        }
    }
    let [d, gk, ge, sd, hold, sgk] = e;
    let [wd, wu, wh, wl, wp] = wrists;
    let [mt, mo, moe, mok, sge, smc] = m;
    Report {
        single_detected: score(d),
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
        wrist_detected: score(wd),
        wrist_single_extend_upper_arm: score(wu),
        wrist_single_project_detection: score(wp),
        wrist_sequence_hold_last: score(wh),
        wrist_sequence_extend_last_forearm: score(wl),
    }
}
