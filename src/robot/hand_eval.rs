//! Hand retargeting against ground truth: synthetic human hands with known joint angles
//! (human proportions, three phalanges per finger with the DIP following the PIP, subject
//! sizes ±15 %), optionally with detector-like landmark noise. Both retargeting modes are
//! scored on joint-angle error, fingertip position error, time per frame, and seed 002's
//! own measure: the overlap (IoU) of the robot hand's silhouette at the commanded angles
//! with the human hand's.

use std::time::Instant;

use nalgebra::{Rotation3, Vector3};
use serde::Serialize;

use super::hand::{
    direct_angles, hand_scale, human_targets, optimise, HandModel, OptimiserOptions,
};

type V = Vector3<f64>;

/// A small deterministic generator (no dependency, reproducible across platforms).
pub struct Rng(pub u64);

impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.next().max(1e-12), self.next());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// The joint angles of one synthetic hand, in the robot's joint order where they exist.
#[derive(Clone, Debug)]
pub struct HumanHand {
    /// 21 landmarks in the palm frame, metres.
    pub landmarks: [V; 21],
    /// The angles the robot should take (its joint order), from the hand's geometry.
    pub truth: Vec<f64>,
}

/// Per finger (index, middle, ring, pinky): MCP position in the palm (m, for an average
/// hand) and phalanx lengths (proximal, middle, distal), from adult hand anthropometry
/// (Buchholz et al. 1992 proportions for a 19 cm hand).
const FINGERS: [([f64; 2], [f64; 3]); 4] = [
    ([0.028, 0.088], [0.040, 0.024, 0.019]),
    ([0.007, 0.092], [0.044, 0.028, 0.020]),
    ([-0.013, 0.087], [0.041, 0.027, 0.020]),
    ([-0.031, 0.078], [0.033, 0.020, 0.018]),
];
/// Thumb CMC position and metacarpal, proximal, distal lengths.
const THUMB: ([f64; 2], [f64; 3]) = ([0.022, 0.022], [0.042, 0.032, 0.026]);

fn rot_x(a: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&V::x_axis(), a)
}

/// Generates one hand from `rng`, its joint truth laid out as `model`'s joints.
pub fn synthesize(model: &HandModel, rng: &mut Rng, noise_m: f64) -> HumanHand {
    let size = rng.uniform(0.85, 1.15);
    let spread = rng.uniform(0.0, 0.3);
    let mut lm = [V::zeros(); 21];
    let mut truth = vec![0.0; model.dof()];
    let mut set = |name: &str, v: f64| {
        if let Some(i) = model.joints.iter().position(|j| j.name == name) {
            truth[i] = v;
        }
    };
    set("finger_spread", spread);
    let names = ["index", "middle", "ring", "pinky"];
    let splay = [spread, 0.0, -spread / 2.0, -spread];
    for (k, ((base, bones), name)) in FINGERS.iter().zip(names).enumerate() {
        let mcp = rng.uniform(0.0, 1.4);
        let pip = rng.uniform(0.0, 1.6);
        let dip = pip * 2.0 / 3.0;
        let jitter = V::new(rng.normal() * 0.002, rng.normal() * 0.002, 0.0);
        let b = (V::new(base[0], base[1], 0.0) + jitter) * size;
        let r0 = Rotation3::from_axis_angle(&V::z_axis(), splay[k]) * rot_x(mcp);
        let p1 = b + r0 * V::y() * bones[0] * size;
        let r1 = r0 * rot_x(pip);
        let p2 = p1 + r1 * V::y() * bones[1] * size;
        let r2 = r1 * rot_x(dip);
        let p3 = p2 + r2 * V::y() * bones[2] * size;
        let i0 = 5 + 4 * k;
        lm[i0] = b;
        lm[i0 + 1] = p1;
        lm[i0 + 2] = p2;
        lm[i0 + 3] = p3;
        set(&format!("{name}_mcp"), mcp);
        // The robot's second bone is the chord from the PIP to the tip.
        set(&format!("{name}_pip"), (p1 - b).angle(&(p3 - p1)));
    }
    let (base, bones) = THUMB;
    let opposition = rng.uniform(0.0, 1.3);
    let t_mcp = rng.uniform(0.0, 1.0);
    let t_ip = rng.uniform(0.0, 1.2);
    let cmc = V::new(base[0], base[1], 0.0) * size;
    // The metacarpal leans 0.7 rad towards the index side and swings about the palm's y.
    let r0 = Rotation3::from_axis_angle(&(-V::y_axis()), opposition)
        * Rotation3::from_axis_angle(&V::z_axis(), -0.7);
    let m = cmc + r0 * V::y() * bones[0] * size;
    let r1 = r0 * rot_x(t_mcp);
    let ip = m + r1 * V::y() * bones[1] * size;
    let r2 = r1 * rot_x(t_ip);
    let tip = ip + r2 * V::y() * bones[2] * size;
    lm[1] = cmc;
    lm[2] = m;
    lm[3] = ip;
    lm[4] = tip;
    set("thumb_opposition", opposition);
    set("thumb_mcp", t_mcp);
    set("thumb_ip", t_ip);
    if noise_m > 0.0 {
        for p in lm.iter_mut() {
            *p += V::new(rng.normal(), rng.normal(), rng.normal()) * noise_m;
        }
    }
    HumanHand {
        landmarks: lm,
        truth,
    }
}

/// The hand's silhouette on the palm plane: a capsule per bone, rasterised on a grid
/// covering [−0.08, 0.08] × [−0.02, 0.22] m (each capsule over its bounding box only).
fn silhouette(bones: &[(V, V)], radius: f64, grid: usize) -> Vec<bool> {
    let (x0, y0, h) = (-0.08, -0.02, 0.24);
    let w = h * 2.0 / 3.0;
    let (cw, ch) = (w / grid as f64, h / grid as f64);
    let mut out = vec![false; grid * grid];
    let cell = |v: f64, lo: f64, size: f64| ((v - lo) / size).floor();
    for (a, b) in bones {
        let (a, b) = (a.xy(), b.xy());
        let ab = b - a;
        // Only the cells of the capsule's bounding box.
        let span = |lo: f64, hi: f64, origin: f64, size: f64| {
            let from = cell(lo - radius, origin, size).max(0.0) as usize;
            let to = (cell(hi + radius, origin, size) + 1.0).clamp(0.0, grid as f64) as usize;
            from..to
        };
        for r in span(a.y.min(b.y), a.y.max(b.y), y0, ch) {
            for c in span(a.x.min(b.x), a.x.max(b.x), x0, cw) {
                let p =
                    nalgebra::Vector2::new(x0 + (c as f64 + 0.5) * cw, y0 + (r as f64 + 0.5) * ch);
                let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                if (p - (a + ab * t)).norm() <= radius {
                    out[r * grid + c] = true;
                }
            }
        }
    }
    out
}

fn iou(a: &[bool], b: &[bool]) -> f64 {
    let inter = a.iter().zip(b).filter(|(x, y)| **x && **y).count();
    let union = a.iter().zip(b).filter(|(x, y)| **x || **y).count();
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// The bones drawn for a silhouette: wrist → each finger's base, then along each finger.
fn human_bones(lm: &[V; 21]) -> Vec<(V, V)> {
    let mut out = Vec::new();
    for f in crate::hands::topology::FINGERS {
        out.push((lm[0], lm[f[0]]));
        for w in f.windows(2) {
            out.push((lm[w[0]], lm[w[1]]));
        }
    }
    out
}

fn robot_bones(model: &HandModel, q: &[f64], lm_base: &[V; 21]) -> Vec<(V, V)> {
    // The robot's finger bases are where the chain to its middle joint starts; using the
    // human's (scaled) bases for the palm keeps the comparison about the fingers.
    let k = model.keypoints(q);
    let mut out = Vec::new();
    for (f, chain) in crate::hands::topology::FINGERS.iter().enumerate() {
        let base = lm_base[if f == 0 { chain[1] } else { chain[0] }];
        out.push((lm_base[0], base));
        out.push((base, k[f][0].coords));
        out.push((k[f][0].coords, k[f][1].coords));
    }
    out
}

/// One method's scores.
#[derive(Clone, Debug, Default, Serialize)]
pub struct MethodScore {
    pub method: &'static str,
    pub angle_mean_deg: f64,
    pub angle_p95_deg: f64,
    pub tip_mean_mm: f64,
    pub tip_p95_mm: f64,
    pub silhouette_iou: f64,
    pub us_per_frame: f64,
}

fn percentile(mut v: Vec<f64>, p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(((v.len() as f64 - 1.0) * p).round() as usize)
        .copied()
        .unwrap_or(f64::NAN)
}

/// Scores home (no retargeting), direct angles and the vector optimiser on `n` hands.
pub fn evaluate(model: &HandModel, n: usize, seed: u64, noise_m: f64) -> Vec<MethodScore> {
    let mut rng = Rng(seed);
    // Through the palm frame the service computes from landmarks, not the generator's.
    let hands: Vec<HumanHand> = (0..n)
        .map(|_| {
            let mut h = synthesize(model, &mut rng, noise_m);
            if let Some(frame) = super::hand::palm_frame(&h.landmarks, false) {
                h.landmarks = super::hand::in_palm(&h.landmarks, &frame);
            }
            h
        })
        .collect();
    let home = vec![0.0; model.dof()];
    let options = OptimiserOptions::default();
    let mut scores = Vec::new();
    for method in ["home", "direct", "optimiser"] {
        let (mut angles, mut tips, mut ious) = (Vec::new(), Vec::new(), Vec::new());
        let q_prev = home.clone();
        let started = Instant::now();
        let mut solved = Vec::with_capacity(n);
        for h in &hands {
            let q = match method {
                "home" => home.clone(),
                "direct" => direct_angles(model, &h.landmarks, &q_prev),
                _ => {
                    let scale = hand_scale(model, &h.landmarks);
                    let targets = human_targets(&h.landmarks, scale);
                    // Independent hands: start (and regularise) from the direct angles, as
                    // a stream starts from its previous command.
                    let q0 = direct_angles(model, &h.landmarks, &q_prev);
                    optimise(model, &targets, &q0, &options).0
                }
            };
            solved.push(q);
        }
        let us = started.elapsed().as_secs_f64() * 1e6 / n.max(1) as f64;
        for (h, q) in hands.iter().zip(&solved) {
            for (a, b) in q.iter().zip(&h.truth) {
                angles.push((a - b).abs().to_degrees());
            }
            let scale = hand_scale(model, &h.landmarks);
            let targets = human_targets(&h.landmarks, scale);
            let k = model.keypoints(q);
            for f in 0..5 {
                tips.push((k[f][1].coords - targets[f][1]).norm() * 1e3);
            }
            let scaled = h.landmarks.map(|p| p * scale);
            let human = silhouette(&human_bones(&scaled), 0.008, 96);
            let robot = silhouette(&robot_bones(model, q, &scaled), 0.008, 96);
            ious.push(iou(&human, &robot));
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        scores.push(MethodScore {
            method,
            angle_mean_deg: mean(&angles),
            angle_p95_deg: percentile(angles.clone(), 0.95),
            tip_mean_mm: mean(&tips),
            tip_p95_mm: percentile(tips.clone(), 0.95),
            silhouette_iou: mean(&ious),
            us_per_frame: us,
        });
    }
    scores
}

/// The optimiser's per-frame time on streams of slowly moving hands (warm-started from
/// the previous frame), µs.
pub fn stream_time(model: &HandModel, frames: usize) -> f64 {
    let mut rng = Rng(3);
    let a = synthesize(model, &mut rng, 0.0);
    let b = synthesize(model, &mut rng, 0.0);
    let mut q = vec![0.0; model.dof()];
    let options = OptimiserOptions::default();
    let started = Instant::now();
    for i in 0..frames {
        let t = (i as f64 / frames as f64 * std::f64::consts::TAU).sin() * 0.5 + 0.5;
        let lm: [V; 21] = std::array::from_fn(|k| a.landmarks[k] * (1.0 - t) + b.landmarks[k] * t);
        let scale = hand_scale(model, &lm);
        q = optimise(model, &human_targets(&lm, scale), &q, &options).0;
    }
    started.elapsed().as_secs_f64() * 1e6 / frames.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> HandModel {
        HandModel::from_urdf(include_str!("../../robots/hands/hand12.urdf")).unwrap()
    }

    #[test]
    fn the_hand_has_twelve_actuated_joints() {
        let m = model();
        assert_eq!(m.dof(), 12);
        let names: Vec<&str> = m.joints.iter().map(|j| j.name.as_str()).collect();
        assert!(names.contains(&"finger_spread") && names.contains(&"thumb_opposition"));
        // Flexing the index curls its tip towards +z (into the palm).
        let mut q = vec![0.0; 12];
        let open = m.keypoints(&q)[1][1];
        q[names.iter().position(|n| *n == "index_mcp").unwrap()] = 1.0;
        assert!(m.keypoints(&q)[1][1].z > open.z + 0.03);
    }

    #[test]
    fn both_modes_recover_known_hands_and_the_optimiser_places_the_tips() {
        let m = model();
        // A small set, for debug builds (`hand-eval` runs 2000).
        let s = evaluate(&m, 60, 11, 0.0);
        let by = |name: &str| s.iter().find(|x| x.method == name).unwrap().clone();
        let (home, direct, opt) = (by("home"), by("direct"), by("optimiser"));
        println!("{s:#?}");
        assert!(direct.angle_mean_deg < 5.0, "{direct:?}");
        assert!(opt.tip_mean_mm < 10.0, "{opt:?}");
        assert!(
            opt.tip_mean_mm < direct.tip_mean_mm,
            "the optimiser targets the tips"
        );
        assert!(
            opt.silhouette_iou > home.silhouette_iou + 0.1,
            "{opt:?} vs {home:?}"
        );
    }
}
