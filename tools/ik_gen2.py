#!/usr/bin/env python3
"""Second, independently written IK data generator for issue 17 (numpy only).

Written without reading tools/ik_data.py, tools/train_ik_mlp.py or src/ik/, so that a model
trained on one generator can be tested out of distribution on the other. Only the JSON format
of tests/fixtures/ik/holdout_subject.json was taken from the first generator.

Coordinates
-----------
Metres, origin at the hip centre, x toward the person's left (left joints have x > 0), y DOWN
(shoulders have y < 0), and, by default (`--forward-z -1`), z BACKWARD: forward, the direction
the arms reach in and the side the camera is on, is −z. That is MediaPipe's convention for a
person facing the camera (smaller z = closer to the camera; BlazePose world landmarks, and
src/robot/human.rs's torso frame). The body is built from explicit anatomical direction
vectors (lateral, down, forward) and z is negated on output. `--forward-z 1` writes the
mirror image (z forward), which is what this generator first wrote: issue 17's check found
that tools/ik_data.py then had the upper arm flexing to +z but the elbow bending to −z, so the
two generators disagreed about which way an elbow bends; both now write MediaPipe's axes.

Body model (one subject per hold-out case / sequence / training sample)
-----------------------------------------------------------------------
ANSUR-II-like (approximate values recalled from ANSUR II summaries and segment-length/stature
ratios, not copied from a table): sex mix 60 % male; stature N(1.756, 0.069) m men, N(1.629, 0.064) m women,
truncated to ±3 SD. Joint-centre segment lengths are stature × a sex-specific ratio × exp(r),
with r a correlated individual residual (SD 3–4.5 %; correlation 0.55 upper arm–forearm,
0.3 arm–shoulder, 0.25 shoulder–hip, 0.2 torso with others):
  upper arm (shoulder–elbow centre)   0.186 H men / 0.183 H women   (≈ 0.327 / 0.298 m)
  forearm (elbow–wrist centre)        0.146 H / 0.141 H             (≈ 0.256 / 0.230 m)
  shoulder width (joint centres)      0.198 H / 0.184 H             (≈ 0.348 / 0.300 m)
  hip width (landmark to landmark)    0.158 H / 0.172 H
  torso height (hip → shoulder centre) 0.288 H / 0.285 H
Shoulders sit rigidly on the trunk (shoulder centre slightly forward of the hips, N(1, 1.5) cm),
both arms share the subject's lengths. The pelvis is turned about the vertical by a yaw
uniform in ±35°; the trunk is then tilted about the hip centre: forward lean N(4°, 5°) clipped
to −8…15°, side roll N(0°, 3°) clipped to ±8°.

Arm kinematics (per side, in the trunk frame)
---------------------------------------------
Upper-arm direction u = cos a (cos f down + sin f fwd) + sin a lat_side, with f = flexion
(−30…150°) and a = abduction (0…120°; 15 % of poses are cross-body adduction −35…0°, only with
flexion ≥ 20°). Humeral rotation h (−90° external … +80° internal) turns the elbow's bending
plane about u, starting from r = −sin f down + cos f fwd (forearm forward when the arm hangs);
internal rotation moves the forearm medially. Elbow flexion e 5…140° is the angle between upper
arm and forearm. All angles are drawn uniformly; poses are rejected when the upper arm points
more than 30° behind the frontal plane or the elbow or wrist lies inside the trunk box (the
rejection makes the marginals slightly non-uniform; `--self-check` prints the coverage).

Motions (sequences: 30 fps, 2–4 s, 60 per hold-out set)
-------------------------------------------------------
  minjerk   2–5 random valid via-poses per arm, minimum-jerk (10s³−15s⁴+6s⁵) between them,
            random segment durations with holds
  periodic  each arm angle a sinusoid (0.3–1.4 Hz, random phase) about a valid pose
  wave      arm raised (flexion/abduction 60–140°), elbow 40–110°, humeral rotation and elbow
            oscillating at 1–2.5 Hz
  circle    flexion and abduction on an ellipse (90° phase), 0.3–0.9 Hz
Angles are clipped to the joint ranges; a sequence in which any frame fails the pose test is
redrawn. The trunk yaw also drifts (up to ±10° sinusoid) within ±35°.

Observation models (tags in the *.tags.json sidecar, same order as the sequences)
------------------------------------------------------------------------------
  noise     every reported joint: isotropic Gaussian, σ ~ U(3, 12) mm per sequence/case.
  occluded  an occluded elbow (wrist too with p = 0.3 in sequences, 0.25 single) is reported
            with visibility 0.3·Beta(1.2, 4) at one of:
              "noise15": the true position + isotropic σ = 15 cm per axis (AR(1), ρ = 0.9,
                         between frames in sequences);
              "drift":   moving away from the body (outward from the trunk axis) at
                         0.2–0.6 m/s from the true position where it started (single frames:
                         an outward offset of 10–30 cm), + 2 cm noise;
              "freeze":  the last value reported before the occlusion (sequences only).
            Sequences: 1–2 episodes of 0.3–1.5 s, model p = 0.4 / 0.3 / 0.3.
            Single frames: every case has an occluded elbow (left 45 %, right 45 %, both 10 %),
            model p = 0.7 noise15 / 0.3 drift.
  flip      left and right arm labels swapped (elbows and wrists, shoulders too with p = 0.5)
            with high visibility: p = 0.3 of sequences (2–10 frames), 0.1 of single cases.
Visible joints have visibility 1 − 0.1·Beta(2, 3) (0.9–1).

Outputs
-------
`--out DIR` writes DIR/holdout_single.json (400 one-frame "sequences", motion "single") and
DIR/holdout_seq.json (60 sequences), each in the fixture's format, plus *.tags.json sidecars
({"sequences": [{"noise_sigma", "episodes": [{"model", "joints", "start", "end"}], "flip":
[start, end] | null, "angles": first frame's [left, right] × [flex, abd, rot, elbow] deg}]});
frames are [start, end) and episodes name the TRUE joint: inside a flip its report (and its low
visibility) appears under the other side's label. The single set uses --seed, the sequence set
--seed + 1.
`--train N --train-out FILE.npz` writes N single-frame samples drawn like the single hold-out
(`--train-kind seq`: N sequences of 90 frames):
  truth (N, 8, 3) float32, observed (N, 8, 3) float32, visibility (N, 8) float32,
  bones (N, 3) float32 [upper_arm, forearm, shoulder_width], angles (N, 2, 4) float32 degrees,
  occluded (N, 8) bool (reported by an occlusion model), flipped (N,) bool;
  with --train-kind seq every array gains a frame axis after N (bones and flipped do not).
Everything is seeded (`--seed`, default 1702 hold-outs; training uses seed + 1000 so it never
reproduces a hold-out case) and deterministic.

  make ik-data2   # = the two commands below, in tools/.venv-train (numpy from
                  # tools/requirements-train.txt)
  tools/.venv-train/bin/python tools/ik_gen2.py --out tests/fixtures/ik2 --self-check
  tools/.venv-train/bin/python tools/ik_gen2.py --train 200000 --train-out .local/ik2_train.npz
"""

import argparse
import json
import os
import sys

import numpy as np

JOINTS = ["left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
          "left_wrist", "right_wrist", "left_hip", "right_hip"]
LS, RS, LE, RE, LW, RW, LH, RH = range(8)
FPS = 30
D2R = np.pi / 180.0

FLEX = (-30.0, 150.0)
ABD = (0.0, 120.0)
ADD = (-35.0, 0.0)   # cross-body adduction
ROT = (-90.0, 80.0)  # humeral rotation, + internal
ELB = (5.0, 140.0)
P_CROSS = 0.15
YAW = 35.0

# Sex-specific stature (mean, SD) m and segment/stature ratios: ua, fa, sw, hw, torso.
STATURE = {"m": (1.756, 0.069), "f": (1.629, 0.064)}
RATIO = {"m": np.array([0.186, 0.146, 0.198, 0.158, 0.288]),
         "f": np.array([0.183, 0.141, 0.184, 0.172, 0.285])}
RES_SD = np.array([0.035, 0.035, 0.040, 0.045, 0.030])
RES_CORR = np.array([
    [1.00, 0.55, 0.30, 0.20, 0.20],
    [0.55, 1.00, 0.30, 0.20, 0.20],
    [0.30, 0.30, 1.00, 0.25, 0.20],
    [0.20, 0.20, 0.25, 1.00, 0.20],
    [0.20, 0.20, 0.20, 0.20, 1.00]])
RES_CHOL = np.linalg.cholesky(RES_CORR * np.outer(RES_SD, RES_SD))

SINGLE_OCC_P = {"noise15": 0.7, "drift": 0.3}
SEQ_OCC_P = {"noise15": 0.4, "drift": 0.3, "freeze": 0.3}
P_FLIP_SEQ, P_FLIP_SINGLE = 0.3, 0.1
P_WRIST_SEQ, P_WRIST_SINGLE = 0.3, 0.25
MOTIONS = ["minjerk", "periodic", "wave", "circle"]


# ----------------------------------------------------------------------------- body model

def sample_subjects(rng, n):
    """n subjects: dict of (n,) arrays of lengths (m), sex (True = male) and the trunk posture
    angles (rad)."""
    male = rng.random(n) < 0.6
    mu = np.where(male, STATURE["m"][0], STATURE["f"][0])
    sd = np.where(male, STATURE["m"][1], STATURE["f"][1])
    h = mu + sd * np.clip(rng.standard_normal(n), -3, 3)
    res = rng.standard_normal((n, 5)) @ RES_CHOL.T
    ratio = np.where(male[:, None], RATIO["m"], RATIO["f"])
    ua, fa, sw, hw, th = (h[:, None] * ratio * np.exp(res)).T
    return {
        "male": male, "stature": h, "upper_arm": ua, "forearm": fa, "shoulder_width": sw,
        "hip_width": hw, "torso": th, "shoulder_fwd": 0.01 + 0.015 * rng.standard_normal(n),
        "yaw": rng.uniform(-YAW, YAW, n) * D2R,
        "lean": np.clip(rng.normal(4.0, 5.0, n), -8.0, 15.0) * D2R,
        "roll": np.clip(rng.normal(0.0, 3.0, n), -8.0, 8.0) * D2R,
    }


def subset(subj, idx):
    return {k: v[idx] for k, v in subj.items()}


def col(v):
    """(n,) → (n, 1) so that a per-subject value broadcasts over (n or T, 3); (1,) works for
    every frame of one subject."""
    return np.asarray(v, float).reshape(-1, 1)


def trunk_frames(yaw, lean, roll):
    """Pelvis and trunk bases as rows (lat, down, fwd) in (left, down, forward) coordinates.

    yaw: (T,); lean, roll: (T,) or (1,). Returns pelvis (T,3,3) and trunk (T,3,3)."""
    T = yaw.shape[0]
    lean, roll = np.broadcast_to(lean, (T,)), np.broadcast_to(roll, (T,))
    lat = np.stack([np.cos(yaw), np.zeros(T), np.sin(yaw)], -1)
    fwd = np.stack([-np.sin(yaw), np.zeros(T), np.cos(yaw)], -1)
    down = np.tile([0.0, 1.0, 0.0], (T, 1))
    pelvis = np.stack([lat, down, fwd], 1)
    up = -down
    # lean: up tilts toward fwd; roll: up tilts toward lat (explicit vectors, no handedness).
    up1 = np.cos(lean)[:, None] * up + np.sin(lean)[:, None] * fwd
    fwd1 = np.cos(lean)[:, None] * fwd - np.sin(lean)[:, None] * up
    up2 = np.cos(roll)[:, None] * up1 + np.sin(roll)[:, None] * lat
    lat2 = np.cos(roll)[:, None] * lat - np.sin(roll)[:, None] * up1
    trunk = np.stack([lat2, -up2, fwd1], 1)
    return pelvis, trunk


def arm_dirs(trunk, side, ang):
    """Unit upper-arm and forearm directions. trunk (T,3,3); ang (T,4) deg [flex, abd, rot, elb];
    side +1 left, -1 right."""
    f, a, h, e = (ang[:, i:i + 1] * D2R for i in range(4))
    lat, down, fwd = trunk[:, 0] * side, trunk[:, 1], trunk[:, 2]
    u = np.cos(a) * (np.cos(f) * down + np.sin(f) * fwd) + np.sin(a) * lat
    r = -np.sin(f) * down + np.cos(f) * fwd
    # cross(down, fwd) = trunk lateral (left), so the medial direction is -side * cross(u, r).
    m = -side * np.cross(u, r)
    fore = np.cos(e) * u + np.sin(e) * (np.cos(h) * r + np.sin(h) * m)
    return u, fore


def build(subj, yaw, ang_l, ang_r):
    """Truth landmarks (T,8,3) in (left, down, forward) coordinates: T frames of one subject
    (subject arrays of shape (1,)) or T subjects of one frame each (arrays of shape (T,))."""
    T = yaw.shape[0]
    pelvis, trunk = trunk_frames(yaw, subj["lean"], subj["roll"])
    X = np.zeros((T, 8, 3))
    X[:, LH] = 0.5 * col(subj["hip_width"]) * pelvis[:, 0]
    X[:, RH] = -X[:, LH]
    sc = -col(subj["torso"]) * trunk[:, 1] + col(subj["shoulder_fwd"]) * trunk[:, 2]
    X[:, LS] = sc + 0.5 * col(subj["shoulder_width"]) * trunk[:, 0]
    X[:, RS] = sc - 0.5 * col(subj["shoulder_width"]) * trunk[:, 0]
    for side, s, e, w, ang in ((1, LS, LE, LW, ang_l), (-1, RS, RE, RW, ang_r)):
        u, fo = arm_dirs(trunk, side, ang)
        X[:, e] = X[:, s] + col(subj["upper_arm"]) * u
        X[:, w] = X[:, e] + col(subj["forearm"]) * fo
    return X, trunk


def pose_ok(subj, X, trunk):
    """Per-frame validity: upper arm at most 30° behind the frontal plane, elbows and wrists
    outside the trunk box."""
    ok = np.ones(X.shape[0], bool)
    sc = 0.5 * (X[:, LS] + X[:, RS])
    for s, e, w in ((LS, LE, LW), (RS, RE, RW)):
        u = (X[:, e] - X[:, s]) / col(subj["upper_arm"])
        ok &= np.einsum("ti,ti->t", u, trunk[:, 2]) >= -0.5
        for j in (e, w):
            p = X[:, j] - sc
            pl = np.einsum("ti,ti->t", p, trunk[:, 0])
            pd = np.einsum("ti,ti->t", p, trunk[:, 1])
            pf = np.einsum("ti,ti->t", p, trunk[:, 2])
            inside = ((np.abs(pl) < 0.42 * subj["shoulder_width"]) & (pf > -0.13)
                      & (pf < 0.10) & (pd > -0.02) & (pd < subj["torso"] + 0.05))
            ok &= ~inside
    return ok


def sample_arm_angles(rng, n):
    """n uniform arm angle vectors (deg) [flex, abd, rot, elbow] before the validity test."""
    ang = np.empty((n, 4))
    ang[:, 0] = rng.uniform(*FLEX, n)
    cross = rng.random(n) < P_CROSS
    ang[:, 1] = np.where(cross, rng.uniform(*ADD, n), rng.uniform(*ABD, n))
    ang[cross, 0] = rng.uniform(20.0, FLEX[1], cross.sum())
    ang[:, 2] = rng.uniform(*ROT, n)
    ang[:, 3] = rng.uniform(*ELB, n)
    return ang


def valid_poses(rng, subj, yaw):
    """One valid pose per subject (arrays (n,)) at yaw (n,), redrawing rejected poses:
    (X (n,8,3), trunk (n,3,3), ang_l (n,4), ang_r (n,4))."""
    n = yaw.shape[0]
    al, ar = sample_arm_angles(rng, n), sample_arm_angles(rng, n)
    X, trunk = build(subj, yaw, al, ar)
    bad = np.flatnonzero(~pose_ok(subj, X, trunk))
    while bad.size:
        sb = subset(subj, bad)
        al[bad], ar[bad] = sample_arm_angles(rng, bad.size), sample_arm_angles(rng, bad.size)
        X[bad], trunk[bad] = build(sb, yaw[bad], al[bad], ar[bad])
        bad = bad[~pose_ok(sb, X[bad], trunk[bad])]
    return X, trunk, al, ar


# ----------------------------------------------------------------------------- motions

def clip_angles(ang):
    lo = np.array([FLEX[0], ADD[0], ROT[0], ELB[0]])
    hi = np.array([FLEX[1], ABD[1], ROT[1], ELB[1]])
    return np.clip(ang, lo, hi)


def minjerk(rng, vias, T):
    """Minimum-jerk interpolation through via-poses (k,4) over T frames with random timing."""
    k = vias.shape[0]
    w = rng.uniform(0.5, 1.5, k - 1)
    knots = np.concatenate([[0.0], np.cumsum(w)]) / w.sum() * (T - 1)
    t = np.arange(T, dtype=float)
    out = np.empty((T, 4))
    for i in range(k - 1):
        hold = rng.uniform(0.0, 0.25) * (knots[i + 1] - knots[i])  # a pause at the via-point
        t0, t1 = knots[i] + hold, knots[i + 1]
        sel = (t >= knots[i]) & (t <= t1)
        s = np.clip((t[sel] - t0) / max(t1 - t0, 1e-9), 0.0, 1.0)
        s = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        out[sel] = vias[i] + s[:, None] * (vias[i + 1] - vias[i])
    return out


def motion_angles(rng, kind, subj, T, yaw):
    """Arm angles (T,4) for both arms of one motion."""
    t = np.arange(T) / FPS
    res = []
    for _ in range(2):
        if kind == "minjerk":
            k = int(rng.integers(2, 6))
            vias = valid_poses(rng, subset(subj, np.zeros(k, int)), np.full(k, yaw))[2]
            a = minjerk(rng, vias, T)
        elif kind == "periodic":
            c = valid_poses(rng, subj, np.array([yaw]))[2][0]
            amp = rng.uniform([5, 5, 10, 10], [35, 30, 50, 45])
            fr = rng.uniform(0.3, 1.4, 4)
            ph = rng.uniform(0, 2 * np.pi, 4)
            a = c + amp * np.sin(2 * np.pi * fr * t[:, None] + ph)
        elif kind == "wave":
            c = np.array([rng.uniform(60, 140), rng.uniform(30, 110), rng.uniform(-60, 20),
                          rng.uniform(40, 110)])
            fr = rng.uniform(1.0, 2.5)
            ph = rng.uniform(0, 2 * np.pi)
            amp = np.array([rng.uniform(0, 8), rng.uniform(0, 8), rng.uniform(20, 45),
                            rng.uniform(10, 30)])
            a = c + amp * np.sin(2 * np.pi * fr * t[:, None] + np.array([ph, ph, ph, ph + 1.2]))
        else:  # circle
            c = np.array([rng.uniform(40, 100), rng.uniform(30, 80), rng.uniform(-40, 40),
                          rng.uniform(10, 90)])
            fr = rng.uniform(0.3, 0.9)
            ph = rng.uniform(0, 2 * np.pi)
            rad = rng.uniform(15, 40, 2)
            a = np.tile(c, (T, 1))
            a[:, 0] += rad[0] * np.sin(2 * np.pi * fr * t + ph)
            a[:, 1] += rad[1] * np.cos(2 * np.pi * fr * t + ph)
        res.append(clip_angles(a))
    return res


def sample_sequence(rng, T=None):
    """One subject performing one motion: (subj, motion, truth (T,8,3), trunk, ang (T,2,4))."""
    subj = sample_subjects(rng, 1)
    if T is None:
        T = int(rng.integers(2 * FPS, 4 * FPS + 1))
    kind = MOTIONS[int(rng.integers(len(MOTIONS)))]
    t = np.arange(T) / FPS
    while True:
        swing = rng.uniform(0, 10) * D2R * np.sin(2 * np.pi * rng.uniform(0.05, 0.3) * t
                                                   + rng.uniform(0, 2 * np.pi))
        yaw = np.clip(subj["yaw"][0] + swing, -YAW * D2R, YAW * D2R)
        al, ar = motion_angles(rng, kind, subj, T, subj["yaw"][0])
        X, trunk = build(subj, yaw, al, ar)
        if pose_ok(subj, X, trunk).all():
            return subj, kind, X, trunk, np.stack([al, ar], 1)


# ----------------------------------------------------------------------------- observations

def vis_visible(rng, shape):
    return 1.0 - 0.1 * rng.beta(2.0, 3.0, shape)


def vis_occluded(rng, shape):
    return 0.3 * rng.beta(1.2, 4.0, shape)


def outward(X, trunk, j):
    """Unit direction away from the trunk axis at joint j (T,3): horizontal part of the offset
    from the hip→shoulder axis, falling back to the side's lateral direction."""
    sc = 0.5 * (X[:, LS] + X[:, RS])
    p = X[:, j] - sc
    p = p - np.einsum("ti,ti->t", p, trunk[:, 1])[:, None] * trunk[:, 1]
    side = 1.0 if j in (LS, LE, LW) else -1.0
    n = np.linalg.norm(p, axis=1, keepdims=True)
    d = np.where(n > 0.05, p / np.maximum(n, 1e-9), side * trunk[:, 0])
    d = d + 0.5 * side * trunk[:, 0]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def pick(rng, probs):
    keys = list(probs)
    return keys[int(rng.choice(len(keys), p=np.array([probs[k] for k in keys])))]


def observe_sequence(rng, X, trunk):
    """Observed landmarks, visibility and tags for one sequence (T,8,3)."""
    T = X.shape[0]
    sigma = rng.uniform(0.003, 0.012)
    obs = X + sigma * rng.standard_normal(X.shape)
    vis = vis_visible(rng, (T, 8))
    episodes, occupied = [], np.zeros((T, 8), bool)
    for _ in range(int(rng.integers(1, 3))):
        side = int(rng.integers(2))
        joints = [(LE, RE)[side]] + ([(LW, RW)[side]] if rng.random() < P_WRIST_SEQ else [])
        n = int(rng.integers(int(0.3 * FPS), int(1.5 * FPS) + 1))
        start = int(rng.integers(0, T - n + 1))
        if occupied[start:start + n, joints].any():
            continue
        model = pick(rng, SEQ_OCC_P)
        for j in joints:
            sl = slice(start, start + n)
            if model == "noise15":
                e = np.empty((n, 3))
                e[0] = rng.standard_normal(3)
                for k in range(1, n):  # AR(1) with unit stationary variance
                    e[k] = 0.9 * e[k - 1] + np.sqrt(1 - 0.81) * rng.standard_normal(3)
                obs[sl, j] = X[sl, j] + 0.15 * e
            elif model == "drift":
                v = rng.uniform(0.2, 0.6)
                d = outward(X[start:start + 1], trunk[start:start + 1], j)[0]
                tt = np.arange(n)[:, None] / FPS
                obs[sl, j] = X[start, j] + v * tt * d + 0.02 * rng.standard_normal((n, 3))
            else:  # freeze at the last reported value
                obs[sl, j] = obs[start - 1, j] if start > 0 else obs[0, j]
            vis[sl, j] = vis_occluded(rng, n)
            occupied[sl, j] = True
        episodes.append({"model": model, "joints": [JOINTS[j] for j in joints],
                         "start": start, "end": start + n})
    flip = None
    if rng.random() < P_FLIP_SEQ:
        n = int(rng.integers(2, 11))
        start = int(rng.integers(0, T - n + 1))
        pairs = [(LE, RE), (LW, RW)] + ([(LS, RS)] if rng.random() < 0.5 else [])
        for a, b in pairs:
            sl = slice(start, start + n)
            obs[sl, a], obs[sl, b] = obs[sl, b].copy(), obs[sl, a].copy()
            vis[sl, a], vis[sl, b] = vis[sl, b].copy(), vis[sl, a].copy()
        flip = [start, start + n]
    return obs, vis, {"noise_sigma": round(sigma, 4), "episodes": episodes, "flip": flip}


def observe_singles(rng, X, trunk):
    """Observed landmarks, visibility and per-case tags for n single frames X (n,8,3)."""
    n = X.shape[0]
    sigma = rng.uniform(0.003, 0.012, n)
    obs = X + sigma[:, None, None] * rng.standard_normal(X.shape)
    vis = vis_visible(rng, (n, 8))
    u = rng.random(n)
    occ_side = np.stack([(u < 0.45) | (u >= 0.9), u >= 0.45], 1)  # left 45 %, right 45 %, both
    wrist = occ_side & (rng.random((n, 2)) < P_WRIST_SINGLE)
    noise15 = rng.random((n, 2)) < SINGLE_OCC_P["noise15"]  # else drift
    for side, (e, w) in enumerate(((LE, LW), (RE, RW))):
        for j, m in ((e, occ_side[:, side]), (w, wrist[:, side])):
            d = outward(X, trunk, j)
            drift = (X[:, j] + rng.uniform(0.1, 0.3, (n, 1)) * d
                     + 0.02 * rng.standard_normal((n, 3)))
            noisy = X[:, j] + 0.15 * rng.standard_normal((n, 3))
            obs[m, j] = np.where(noise15[m, side][:, None], noisy[m], drift[m])
            vis[m, j] = vis_occluded(rng, int(m.sum()))
    flip = rng.random(n) < P_FLIP_SINGLE
    with_sh = flip & (rng.random(n) < 0.5)
    for a, b, m in ((LE, RE, flip), (LW, RW, flip), (LS, RS, with_sh)):
        obs[m, a], obs[m, b] = obs[m, b], obs[m, a].copy()
        vis[m, a], vis[m, b] = vis[m, b], vis[m, a].copy()
    tags = []
    for i in range(n):
        eps = [{"model": "noise15" if noise15[i, sd] else "drift",
                "joints": [JOINTS[e]] + ([JOINTS[w]] if wrist[i, sd] else []), "start": 0,
                "end": 1} for sd, (e, w) in enumerate(((LE, LW), (RE, RW))) if occ_side[i, sd]]
        tags.append({"noise_sigma": round(float(sigma[i]), 4), "episodes": eps,
                     "flip": [0, 1] if flip[i] else None})
    return obs, vis, tags


def single_cases(rng, n):
    """n single-frame cases, one subject each: (subj, X, obs, vis, tags, angles (n,2,4))."""
    subj = sample_subjects(rng, n)
    X, trunk, al, ar = valid_poses(rng, subj, subj["yaw"])
    obs, vis, tags = observe_singles(rng, X, trunk)
    return subj, X, obs, vis, tags, np.stack([al, ar], 1)


# ----------------------------------------------------------------------------- output

def zsign(a, fz):
    a = a.copy()
    a[..., 2] *= fz
    return a


def r4(a):
    return np.round(a, 4).tolist()


def bones(subj, i=0):
    return {k: round(float(subj[k][i]), 4) for k in ("upper_arm", "forearm", "shoulder_width")}


def holdout_single(seed, n, fz):
    rng = np.random.default_rng(seed)
    subj, X, obs, vis, tags, ang = single_cases(rng, n)
    seqs = []
    for i, tg in enumerate(tags):
        one = slice(i, i + 1)
        seqs.append({"motion": "single", "bones": bones(subj, i), "truth": r4(zsign(X[one], fz)),
                     "observed": r4(zsign(obs[one], fz)), "visibility": r4(vis[one])})
        tg["angles"] = np.round(ang[i], 1).tolist()
    return seqs, tags


def holdout_seq(seed, n, fz):
    rng = np.random.default_rng(seed)
    seqs, tags = [], []
    for _ in range(n):
        subj, kind, X, trunk, ang = sample_sequence(rng)
        obs, vis, tg = observe_sequence(rng, X, trunk)
        seqs.append({"motion": kind, "bones": bones(subj), "truth": r4(zsign(X, fz)),
                     "observed": r4(zsign(obs, fz)), "visibility": r4(vis)})
        tg["angles"] = np.round(ang[0], 1).tolist()
        tags.append(tg)
    return seqs, tags


def write_json(path, obj):
    with open(path, "w") as f:
        json.dump(obj, f, separators=(",", ":"))


def write_holdouts(out, seed, fz, n_single=400, n_seq=60):
    os.makedirs(out, exist_ok=True)
    for name, (seqs, tags) in (("holdout_single", holdout_single(seed, n_single, fz)),
                               ("holdout_seq", holdout_seq(seed + 1, n_seq, fz))):
        write_json(os.path.join(out, name + ".json"),
                   {"joints": JOINTS, "fps": FPS, "sequences": seqs})
        write_json(os.path.join(out, name + ".tags.json"), {"sequences": tags})
        print(f"wrote {out}/{name}.json ({len(seqs)} sequences, "
              f"{os.path.getsize(os.path.join(out, name + '.json')) / 1e6:.2f} MB)")


def occluded_mask(tags, T):
    m = np.zeros((T, 8), bool)
    for ep in tags["episodes"]:
        for j in ep["joints"]:
            m[ep["start"]:ep["end"], JOINTS.index(j)] = True
    return m


def train_set(seed, n, kind, fz, chunk=20000):
    """The training arrays described in the module docstring."""
    rng = np.random.default_rng(seed)
    T = 90
    shp = (n,) if kind == "single" else (n, T)
    truth = np.zeros(shp + (8, 3), np.float32)
    observed = np.zeros_like(truth)
    vis = np.zeros(shp + (8,), np.float32)
    occ = np.zeros(shp + (8,), bool)
    angles = np.zeros(shp + (2, 4), np.float32)
    bn = np.zeros((n, 3), np.float32)
    flipped = np.zeros(n, bool)
    keys = ("upper_arm", "forearm", "shoulder_width")
    if kind == "single":
        for i0 in range(0, n, chunk):
            sl = slice(i0, min(n, i0 + chunk))
            subj, X, obs, v, tags, ang = single_cases(rng, sl.stop - i0)
            truth[sl], observed[sl], vis[sl], angles[sl] = zsign(X, fz), zsign(obs, fz), v, ang
            occ[sl] = np.stack([occluded_mask(tg, 1)[0] for tg in tags])
            bn[sl] = np.stack([subj[k] for k in keys], 1)
            flipped[sl] = [tg["flip"] is not None for tg in tags]
    else:
        for i in range(n):
            subj, _, X, trunk, ang = sample_sequence(rng, T)
            obs, v, tg = observe_sequence(rng, X, trunk)
            truth[i], observed[i], vis[i], angles[i] = zsign(X, fz), zsign(obs, fz), v, ang
            occ[i] = occluded_mask(tg, T)
            bn[i] = [subj[k][0] for k in keys]
            flipped[i] = tg["flip"] is not None
    return {"truth": truth, "observed": observed, "visibility": vis, "bones": bn,
            "angles": angles, "occluded": occ, "flipped": flipped}


# ----------------------------------------------------------------------------- self-check

def self_check(seed, fz, out=None):
    """Regenerates (or reads --out's files) and verifies the stated properties."""
    from ik_gen2_check import run_checks  # kept in its own file to stay short
    return run_checks(sys.modules[__name__], seed, fz, out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", help="write the hold-out JSON files to this directory")
    ap.add_argument("--train", type=int, help="number of training samples (or sequences)")
    ap.add_argument("--train-out", help="training .npz path")
    ap.add_argument("--train-kind", choices=["single", "seq"], default="single")
    ap.add_argument("--seed", type=int, default=1702)
    ap.add_argument("--forward-z", type=int, choices=[1, -1], default=-1,
                    help="-1: forward is -z (MediaPipe's convention, the fixtures'); +1: its mirror image")
    ap.add_argument("--self-check", action="store_true")
    a = ap.parse_args()
    if not (a.out or a.train or a.self_check):
        ap.error("nothing to do: give --out, --train/--train-out or --self-check")
    if a.out:
        write_holdouts(a.out, a.seed, a.forward_z)
    if a.train:
        if not a.train_out:
            ap.error("--train needs --train-out")
        d = train_set(a.seed + 1000, a.train, a.train_kind, a.forward_z)
        np.savez_compressed(a.train_out, **d)
        print(f"wrote {a.train_out}: {a.train} {a.train_kind} samples")
    if a.self_check:
        sys.exit(0 if self_check(a.seed, a.forward_z, a.out) else 1)


if __name__ == "__main__":
    main()
