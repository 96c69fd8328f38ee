//! Human hand landmarks → robot hand joint angles: direct angles and the vector optimiser.

use nalgebra::{DMatrix, DVector, Isometry3, Point3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::model::{HandModel, FINGER_NAMES, V};
use crate::hands::topology::FINGERS;

/// The human hand's palm frame from 21 landmarks (metres or any consistent unit):
/// origin at the wrist, y towards the middle MCP, x towards the index MCP (made
/// perpendicular), z = x × y. `mirror` flips x, for the other hand. `None` when degenerate.
pub fn palm_frame(lm: &[V; 21], mirror: bool) -> Option<Isometry3<f64>> {
    let y = (lm[9] - lm[0]).try_normalize(1e-9)?;
    let side = lm[5] - lm[17];
    let x = (side - y * side.dot(&y)).try_normalize(1e-9)?;
    let x = if mirror { -x } else { x };
    let z = x.cross(&y);
    let r = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[x, y, z]));
    Some(Isometry3::from_parts(
        Translation3::from(lm[0]),
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// The landmarks in the palm frame.
pub fn in_palm(lm: &[V; 21], frame: &Isometry3<f64>) -> [V; 21] {
    let inv = frame.inverse();
    lm.map(|p| inv.transform_point(&Point3::from(p)).coords)
}

fn angle(a: &V, b: &V) -> f64 {
    a.angle(b)
}

/// Direct angles (mode a): each joint from the landmark geometry in the palm frame.
/// - `<f>_mcp`: the proximal phalanx's elevation out of the palm plane (towards +z);
/// - `<f>_pip`: the angle between the proximal phalanx and the chord PIP → tip (the robot's
///   second bone spans the human's middle and distal phalanges);
/// - `thumb_mcp`, `thumb_ip`: the same along CMC → MCP → IP → tip;
/// - `thumb_opposition`: how far the thumb's metacarpal has swung in front of the palm
///   (towards +z), about the palm's y axis;
/// - `finger_spread`: half the angle between the index and pinky proximal phalanges in the
///   palm plane, less their rest splay.
///
/// Joints the model does not name are left at `q0`.
pub fn direct_angles(model: &HandModel, palm: &[V; 21], q0: &[f64]) -> Vec<f64> {
    let mut q = q0.to_vec();
    let mut set = |name: &str, v: f64| {
        if let Some(i) = model.index_of(name) {
            q[i] = v;
        }
    };
    for (f, chain) in FINGER_NAMES.iter().zip(FINGERS) {
        let [a, b, c, tip] = chain;
        if *f == "thumb" {
            set(
                "thumb_mcp",
                angle(&(palm[b] - palm[a]), &(palm[c] - palm[b])),
            );
            set(
                "thumb_ip",
                angle(&(palm[c] - palm[b]), &(palm[tip] - palm[c])),
            );
            let meta = palm[b] - palm[a];
            // The swing of the metacarpal about y, from the palm plane towards +z.
            set("thumb_opposition", meta.z.atan2(meta.x.abs().max(1e-9)));
        } else {
            // Flexion out of the palm plane (valid to 90°, past the joints' 1.6 rad).
            let v = palm[b] - palm[a];
            set(&format!("{f}_mcp"), v.z.atan2(v.x.hypot(v.y)));
            set(
                &format!("{f}_pip"),
                angle(&(palm[b] - palm[a]), &(palm[tip] - palm[b])),
            );
        }
    }
    let planar = |v: V| V::new(v.x, v.y, 0.0);
    let (index, pinky) = (planar(palm[6] - palm[5]), planar(palm[18] - palm[17]));
    set(
        "finger_spread",
        (angle(&index, &pinky) / 2.0 - REST_SPLAY).max(0.0),
    );
    model.clamp(&mut q);
    q
}

/// Half the angle between the index and pinky proximal phalanges that counts as no spread.
/// The robot's fingers are parallel at zero spread, so this is zero; a deployment whose
/// operators rest with splayed fingers can raise it.
const REST_SPLAY: f64 = 0.0;

/// Vector-optimiser settings (dex-retargeting's defaults).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
pub struct OptimiserOptions {
    /// Huber loss δ, metres.
    pub huber_delta: f64,
    /// Weight of ‖q − q_prev‖².
    pub regulariser: f64,
    pub max_iterations: usize,
}

impl Default for OptimiserOptions {
    fn default() -> Self {
        Self {
            huber_delta: 0.02,
            regulariser: 4e-3,
            max_iterations: 30,
        }
    }
}

/// The human's palm → middle-joint and palm → tip vectors, scaled to the robot's size.
pub fn human_targets(palm: &[V; 21], scale: f64) -> [[V; 2]; 5] {
    let mut out = [[V::zeros(); 2]; 5];
    for (k, chain) in FINGERS.iter().enumerate() {
        // The robot's middle joint is the human PIP (IP for the thumb).
        let middle = if k == 0 { chain[2] } else { chain[1] };
        out[k] = [palm[middle] * scale, palm[chain[3]] * scale];
    }
    out
}

/// The scale from the human hand to the robot's: the ratio of wrist → middle tip lengths.
pub fn hand_scale(model: &HandModel, palm: &[V; 21]) -> f64 {
    let q = vec![0.0; model.dof()];
    let robot = model.keypoints(&q)[2][1].coords.norm();
    let human: f64 = FINGERS[2]
        .iter()
        .fold((palm[0], 0.0), |(prev, sum), &i| {
            (palm[i], sum + (palm[i] - prev).norm())
        })
        .1;
    if human > 1e-6 {
        robot / human
    } else {
        1.0
    }
}

/// The vector optimiser (mode b): minimises Σ Huber_δ(‖target − robot(q)‖) + λ‖q − q_prev‖²
/// over the joint limits, by projected Gauss–Newton with Huber weights (iteratively
/// reweighted least squares), starting from `q_prev`. Returns q and the final loss.
pub fn optimise(
    model: &HandModel,
    targets: &[[V; 2]; 5],
    q_prev: &[f64],
    options: &OptimiserOptions,
) -> (Vec<f64>, f64) {
    let n = model.dof();
    let mut q = q_prev.to_vec();
    model.clamp(&mut q);
    let residuals = |q: &[f64]| -> Vec<V> {
        let k = model.keypoints(q);
        let mut r = Vec::with_capacity(10);
        for f in 0..5 {
            for p in 0..2 {
                r.push(k[f][p].coords - targets[f][p]);
            }
        }
        r
    };
    let loss = |r: &[V], q: &[f64]| -> f64 {
        let d = options.huber_delta;
        let data: f64 = r
            .iter()
            .map(|v| {
                let e = v.norm();
                if e <= d {
                    0.5 * e * e
                } else {
                    d * (e - 0.5 * d)
                }
            })
            .sum();
        let reg: f64 = q.iter().zip(q_prev).map(|(a, b)| (a - b) * (a - b)).sum();
        data + options.regulariser * reg
    };
    let mut r = residuals(&q);
    let mut best = loss(&r, &q);
    let h = 1e-6;
    for _ in 0..options.max_iterations {
        // Huber weights per vector.
        let w: Vec<f64> = r
            .iter()
            .map(|v| {
                let e = v.norm();
                if e <= options.huber_delta {
                    1.0
                } else {
                    options.huber_delta / e
                }
            })
            .collect();
        let mut j = DMatrix::<f64>::zeros(30, n);
        for c in 0..n {
            let mut qh = q.clone();
            qh[c] += h;
            let rh = residuals(&qh);
            for (i, (a, b)) in rh.iter().zip(&r).enumerate() {
                let d = (a - b) / h * w[i].sqrt();
                for k in 0..3 {
                    j[(i * 3 + k, c)] = d[k];
                }
            }
        }
        let mut e = DVector::<f64>::zeros(30);
        for (i, v) in r.iter().enumerate() {
            for k in 0..3 {
                e[i * 3 + k] = v[k] * w[i].sqrt();
            }
        }
        let lambda = options.regulariser;
        let mut a = j.transpose() * &j;
        for c in 0..n {
            a[(c, c)] += lambda + 1e-9;
        }
        let reg = DVector::from_iterator(n, q.iter().zip(q_prev).map(|(a, b)| a - b));
        let g = j.transpose() * e + reg * lambda;
        let Some(step) = a.lu().solve(&(-g)) else {
            break;
        };
        let mut next: Vec<f64> = q.iter().zip(step.iter()).map(|(a, b)| a + b).collect();
        model.clamp(&mut next);
        let rn = residuals(&next);
        let ln = loss(&rn, &next);
        if ln >= best - 1e-12 {
            break;
        }
        q = next;
        r = rn;
        best = ln;
    }
    (q, best)
}
