//! The left/right swap detector ([`super::sides`]) on the hold-out sets: its confusion
//! against a generator's own record of its flips, and the sets with its repair applied, so
//! that every fill method can be scored with and without it (docs/ik.md).

use serde::Deserialize;

use super::bones::ArmBones;
use super::eval::{as_frame, Dataset};
use super::sides::{detect, Decision, SideTracker};
use crate::pose::topology::index_of;

/// How the repair is run over a set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Each frame on its own, as `POST /v1/keypoints` does; `bones`: with the true bones in
    /// the request.
    Single { bones: bool },
    /// Each sequence as a stream, frame after frame (bones from proportions: the
    /// evaluation does not replay the session's calibration).
    Stream,
}

/// The detector against the truth, in frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Confusion {
    pub frames: usize,
    /// Frames the generator flipped.
    pub flipped: usize,
    /// Flipped frames whose arms were swapped back.
    pub caught: usize,
    /// Caught frames whose shoulders were also put right (swapped back exactly when the
    /// generator had swapped them).
    pub caught_exactly: usize,
    /// Frames the generator did not flip that the detector swapped.
    pub false_swaps: usize,
    /// Frames left as they are with an exchange more likely than the labels, but not by the
    /// margin: flipped, and not.
    pub ambiguous_flipped: usize,
    pub ambiguous_unflipped: usize,
    /// The weakest evidence for an exchange on a flipped frame, and the strongest on an
    /// unflipped one (nats; the margin lies between when the detector separates them).
    pub flipped_min_nats: Option<f32>,
    pub unflipped_max_nats: Option<f32>,
}

#[derive(Deserialize)]
struct Tags {
    sequences: Vec<SequenceTags>,
}

#[derive(Deserialize)]
struct SequenceTags {
    /// `[start, end)` frames whose left and right labels the generator exchanged.
    flip: Option<[usize; 2]>,
}

/// Per sequence, per frame: whether the generator flipped it, from its `.tags.json`
/// sidecar; `None` when the sidecar does not parse.
pub fn flips_from_tags(tags: &[u8], data: &Dataset) -> Option<Vec<Vec<bool>>> {
    let tags: Tags = serde_json::from_slice(tags).ok()?;
    (tags.sequences.len() == data.sequences.len()).then(|| {
        tags.sequences
            .iter()
            .zip(&data.sequences)
            .map(|(t, s)| {
                (0..s.truth.len())
                    .map(|f| t.flip.is_some_and(|[a, b]| (a..b).contains(&f)))
                    .collect()
            })
            .collect()
    })
}

/// The data set's index of each joint's other-side twin, if it has one in the set.
fn twins(data: &Dataset) -> Vec<Option<usize>> {
    let swap = |n: &str| {
        n.strip_prefix("left_")
            .map(|r| format!("right_{r}"))
            .or_else(|| n.strip_prefix("right_").map(|r| format!("left_{r}")))
    };
    data.joints
        .iter()
        .map(|n| swap(n).and_then(|t| data.joints.iter().position(|m| *m == t)))
        .collect()
}

/// Whether the generator exchanged the shoulders of this frame: the observed left
/// shoulder is nearer the true right one.
fn shoulders_flipped(data: &Dataset, truth: &[[f32; 3]], obs: &[[f32; 3]]) -> bool {
    let at = |n: &str| data.joints.iter().position(|m| m == n);
    let (Some(l), Some(r)) = (at("left_shoulder"), at("right_shoulder")) else {
        return false;
    };
    let d = |a: &[f32; 3], b: &[f32; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>();
    d(&obs[l], &truth[r]) < d(&obs[l], &truth[l])
}

/// `data` with the detector's repair applied to every frame (observations and
/// visibilities relabelled, the truth untouched), and its confusion against `flips`
/// (none flipped when `None`: tools/ik_data.py never flips).
pub fn repaired(
    data: &Dataset,
    threshold: f32,
    mode: Mode,
    flips: Option<&[Vec<bool>]>,
) -> (Dataset, Confusion) {
    let mut out = data.clone();
    let mut c = Confusion::default();
    let twins = twins(data);
    let fps = data.fps.max(1) as f64;
    for (k, seq) in out.sequences.iter_mut().enumerate() {
        let bones = ArmBones {
            upper_arm: seq.bones.upper_arm,
            forearm: seq.bones.forearm,
        };
        let mut tracker = SideTracker::default();
        for f in 0..seq.truth.len() {
            let frame = as_frame(data, &seq.observed[f], &seq.visibility[f]);
            let d: Decision = match mode {
                Mode::Single { bones: true } => detect(&frame, threshold, [Some(bones); 2]),
                Mode::Single { bones: false } => detect(&frame, threshold, [None; 2]),
                Mode::Stream => tracker.observe(&frame, threshold, [None; 2], f as f64 / fps),
            };
            let flipped = flips.is_some_and(|fl| fl[k].get(f).copied().unwrap_or(false));
            c.frames += 1;
            c.flipped += usize::from(flipped);
            if flipped && d.repair.arms {
                c.caught += 1;
                let sh = shoulders_flipped(data, &seq.truth[f], &seq.observed[f]);
                c.caught_exactly += usize::from(sh == d.repair.shoulders);
            }
            c.false_swaps += usize::from(!flipped && d.repair.any());
            c.ambiguous_flipped += usize::from(flipped && d.ambiguous);
            c.ambiguous_unflipped += usize::from(!flipped && d.ambiguous);
            let e = d.evidence_nats;
            if flipped {
                c.flipped_min_nats = Some(c.flipped_min_nats.map_or(e, |m| m.min(e)));
            } else {
                c.unflipped_max_nats = Some(c.unflipped_max_nats.map_or(e, |m| m.max(e)));
            }
            if !d.repair.any() {
                continue;
            }
            let (obs, vis) = (seq.observed[f].clone(), seq.visibility[f].clone());
            for (j, name) in data.joints.iter().enumerate() {
                let (Some(i), Some(t)) = (index_of(name), twins[j]) else {
                    continue;
                };
                if d.repair.moved(i) {
                    seq.observed[f][j] = obs[t];
                    seq.visibility[f][j] = vis[t];
                }
            }
        }
    }
    (out, c)
}
