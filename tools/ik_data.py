#!/usr/bin/env python3
"""Synthetic 3D upper-body motion for training and evaluating arm occlusion fill (issue 4).

3DPW (the IK thesis's data set) cannot be downloaded here and no registry package ships
arm motion capture, so this generator builds it from published human data:

Anthropometry (metres), ANSUR 1988 (Gordon et al., 1989, NATICK/TR-89/044), means ± SD
for men / women, sampled as a 50/50 mixture with correlated segment lengths:
  biacromial breadth     0.411 ± 0.019 / 0.367 ± 0.018
  acromion–radiale       0.336 ± 0.017 / 0.307 ± 0.016   (upper arm)
  radiale–stylion        0.269 ± 0.014 / 0.241 ± 0.013   (forearm)
  shoulder height above hip joint ≈ 0.30 × stature; stature 1.756 ± 0.067 / 1.629 ± 0.064
  hip joint breadth ≈ 0.19 × stature / 0.20 × stature (bitrochanteric scaled)

Joint ranges of motion (degrees), AAOS normal values (Greene & Heckman, 1994):
  shoulder flexion 0..180, extension 0..60, abduction 0..180,
  internal rotation 0..70, external rotation 0..90, elbow flexion 0..150.

Motions (30 fps, 3 s sequences), built from minimum-jerk segments between key poses
(Flash & Hogan, 1985) or smooth periodic terms: reach, wave, point, lift, tool use, and a
range-of-motion sweep (minimum-jerk moves between random poses anywhere in the normal
ranges), the calibration trial that motion-capture corpora such as CMU's and AMASS
include; it teaches poses without teaching any hold-out motion.

Observation model, like a BlazePose detector:
  every joint: Gaussian jitter (σ 8 mm in x/y, 20 mm in depth z) and rare 10 cm outliers;
  occlusion episodes (0.3–1.5 s) on an elbow or a wrist: visibility drops to 0.05–0.4 and
  the reported joint drifts 5–20 cm toward the torso, as BlazePose's guesses do;
  visible joints have visibility 0.8–1.0.

Coordinates: BlazePose world axes (metres; origin between the hips; x to the image's
right, y down, z away from the camera), the person facing the camera, so the person's
left side is at +x.

Splits (all seeded):
  train           subjects with shoulder width between the 10th and 90th percentile,
                  motions reach, wave, point, plus range-of-motion sweeps drawn from
                  their own seed (seed + 1) after the hold-outs, so adding them left the
                  committed hold-outs byte for byte unchanged; plus (issue 17, seed + 2)
                  broad sequences: every joint over its whole range, humeral rotation
                  −90..90°, the body turned ±45° about the vertical;
  holdout_subject subjects outside that band (small and large bodies), same motions;
  holdout_motion  mid-band subjects, unseen motions lift and tool_use.

Usage: python3 tools/ik_data.py --out tests/fixtures/ik [--train-sequences 4000]
Writes <split>.json (evaluation sets, committed) and train.npz (training only; not
committed, regenerated from the seed: `make ik-data`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

FPS = 30
FRAMES = 90
TRAIN_MOTIONS = ["reach", "wave", "point"]
SWEEP = "range_of_motion"  # training only
BROAD = "broad"  # training only: the whole range of every joint, the body turned about the vertical
BROAD_YAW_DEG = 45.0
HOLDOUT_MOTIONS = ["lift", "tool_use"]
JOINTS = ["left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
          "left_hip", "right_hip"]

ANSUR = {  # (mean, sd) men, women
    "shoulder_width": ((0.411, 0.019), (0.367, 0.018)),
    "upper_arm": ((0.336, 0.017), (0.307, 0.016)),
    "forearm": ((0.269, 0.014), (0.241, 0.013)),
    "stature": ((1.756, 0.067), (1.629, 0.064)),
}


def subject(rng: np.random.Generator) -> dict:
    sex = int(rng.integers(2))
    # One latent size factor drives all lengths (r ≈ 0.7 between segments), plus own noise.
    z = rng.standard_normal()
    out = {}
    for key, params in ANSUR.items():
        mean, sd = params[sex]
        own = rng.standard_normal()
        out[key] = mean + sd * (0.7 * z + np.sqrt(1 - 0.49) * own)
    out["torso"] = 0.30 * out["stature"]
    out["hip_width"] = (0.19 if sex == 0 else 0.20) * out["stature"] * 0.5
    return out


def min_jerk(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0, 1)
    return 10 * t**3 - 15 * t**4 + 6 * t**5


def keyframes(rng, poses: list[np.ndarray], frames: int) -> np.ndarray:
    """Minimum-jerk interpolation through key poses spread over the sequence."""
    n = len(poses) - 1
    bounds = np.sort(rng.uniform(0.15, 0.85, n - 1)) if n > 1 else np.array([])
    edges = np.concatenate([[0.0], bounds, [1.0]])
    t = np.linspace(0, 1, frames)
    out = np.empty((frames, len(poses[0])))
    for i in range(n):
        seg = (t >= edges[i]) & (t <= edges[i + 1])
        s = min_jerk((t[seg] - edges[i]) / (edges[i + 1] - edges[i]))
        out[seg] = poses[i] + (poses[i + 1] - poses[i]) * s[:, None]
    return out


def motion_angles(rng, motion: str, frames: int) -> np.ndarray:
    """Per-frame (flexion, abduction, internal rotation, elbow flexion) in degrees."""
    u = lambda a, b: rng.uniform(a, b)  # noqa: E731
    t = np.arange(frames) / FPS
    rest = np.array([u(0, 15), u(5, 20), u(0, 30), u(5, 25)])
    if motion == "reach":
        target = np.array([u(50, 110), u(0, 50), u(-20, 40), u(0, 30)])
        a = keyframes(rng, [rest, np.array([u(30, 60), u(10, 30), u(0, 40), u(80, 120)]), target, rest], frames)
    elif motion == "wave":
        base = keyframes(rng, [rest, np.array([u(20, 60), u(80, 130), u(-60, -10), u(60, 100)])], frames)
        f = u(1.2, 2.5)
        a = base.copy()
        a[:, 3] += u(15, 35) * np.sin(2 * np.pi * f * t) * min_jerk(t / 0.6)
        a[:, 2] += u(10, 25) * np.sin(2 * np.pi * f * t + 0.5) * min_jerk(t / 0.6)
    elif motion == "point":
        p1 = np.array([u(60, 110), u(0, 60), u(-10, 30), u(0, 15)])
        p2 = p1 + np.array([u(-30, 30), u(-30, 30), u(-10, 10), u(0, 10)])
        a = keyframes(rng, [rest, p1, p2, p1], frames)
    elif motion == "lift":
        a = keyframes(rng, [np.array([u(10, 30), u(5, 20), u(0, 20), u(60, 100)]),
                            np.array([u(60, 100), u(5, 25), u(0, 30), u(30, 70)]),
                            np.array([u(120, 170), u(10, 40), u(10, 40), u(10, 40)])], frames)
    elif motion == "tool_use":
        base = np.array([u(30, 60), u(10, 30), u(20, 50), u(80, 100)])
        f = u(1.5, 3.0)
        a = np.tile(base, (frames, 1))
        a[:, 3] += u(20, 40) * np.sin(2 * np.pi * f * t)
        a[:, 0] += u(5, 15) * np.sin(2 * np.pi * f * t + 1.0)
    elif motion == SWEEP:
        a = keyframes(rng, [np.array([u(-40, 175), u(0, 170), u(-80, 65), u(0, 145)]) for _ in range(4)], frames)
    elif motion == BROAD:
        # Anything the joints allow, humeral rotation over its whole range included: the
        # poses a new user may make that no scripted motion above contains.
        a = keyframes(rng, [np.array([u(-60, 180), u(0, 180), u(-90, 90), u(0, 150)]) for _ in range(4)], frames)
        return np.clip(a, [-60, 0, -90, 0], [180, 180, 90, 150])
    else:
        raise ValueError(motion)
    # Keep within the normal ranges of motion (extension as negative flexion).
    lo = np.array([-60, 0, -90, 0])
    hi = np.array([180, 180, 70, 150])
    return np.clip(a, lo, hi)


def rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def arm_points(shoulder, side: int, angles_deg, upper, fore):
    """Elbow and wrist from shoulder angles. side = +1 for the person's left (+x)."""
    flex, abd, rot, elbow = np.radians(angles_deg)
    # At rest the arm hangs along +y (down). Flexion swings it forward (−z, toward the
    # camera), abduction outward (side·x), internal rotation turns it about its own axis;
    # at zero rotation the elbow bends the forearm forward (−z) too, and internal rotation
    # turns it toward the body. (Before issue 17's check this was rot_x(+flex): the upper
    # arm flexed to +z while the forearm bent to −z, an elbow bending backwards.)
    r = rot_z(-side * abd) @ rot_x(-flex) @ rot_y(side * rot)
    d_upper = r @ np.array([0.0, 1.0, 0.0])
    d_fore = r @ np.array([0.0, np.cos(elbow), -np.sin(elbow)])
    e = shoulder + upper * d_upper
    return e, e + fore * d_fore


def sequence(rng, subj: dict, motion: str) -> dict:
    sw, torso = subj["shoulder_width"], subj["torso"]
    sway = np.stack([np.sin(np.arange(FRAMES) / FPS * rng.uniform(0.3, 1.0) + rng.uniform(0, 6)) for _ in range(3)], 1)
    sway *= np.array([0.02, 0.01, 0.02])
    angles = {side: motion_angles(rng, motion, FRAMES) for side in (1, -1)}
    truth = np.zeros((FRAMES, len(JOINTS), 3))
    base_lean = np.radians(rng.normal(0, 4.0))  # a person's own forward/back lean
    for f in range(FRAMES):
        lean = rot_x(base_lean + sway[f, 2])
        for side, (si, ei, wi) in ((1, (0, 2, 4)), (-1, (1, 3, 5))):
            s = lean @ np.array([side * sw / 2, -torso, 0.0]) + sway[f] * np.array([1, 0, 0])
            e, w = arm_points(s, side, angles[side][f], subj["upper_arm"], subj["forearm"])
            truth[f, si], truth[f, ei], truth[f, wi] = s, e, w
        truth[f, 6] = [subj["hip_width"], 0, 0]
        truth[f, 7] = [-subj["hip_width"], 0, 0]
    if motion == BROAD:
        # A person turned away from the camera, the whole sequence (about the vertical y).
        truth = truth @ rot_y(np.radians(rng.uniform(-BROAD_YAW_DEG, BROAD_YAW_DEG))).T
    observed = truth + rng.normal(0, 1, truth.shape) * np.array([0.008, 0.008, 0.020])
    outlier = rng.random(truth.shape[:2]) < 0.003
    observed[outlier] += rng.normal(0, 0.1, (outlier.sum(), 3))
    visibility = rng.uniform(0.8, 1.0, truth.shape[:2])
    # Occlusion episodes on elbows and wrists.
    for joint in (2, 3, 4, 5):
        if rng.random() < (0.7 if joint < 4 else 0.4):
            length = int(rng.uniform(0.3, 1.5) * FPS)
            start = int(rng.integers(0, FRAMES - length))
            span = slice(start, start + length)
            visibility[span, joint] = rng.uniform(0.05, 0.4, length)
            # The detector's guess drifts toward the torso centre line.
            drift = -np.sign(truth[span, joint, 0])[:, None] * np.array([1.0, 0.0, 0.0]) * rng.uniform(0.05, 0.2)
            observed[span, joint] += drift + rng.normal(0, 0.03, (length, 3))
    return {
        "motion": motion,
        "bones": {"upper_arm": subj["upper_arm"], "forearm": subj["forearm"], "shoulder_width": sw},
        "truth": truth,
        "observed": observed,
        "visibility": visibility,
    }


def subjects_in_band(rng, n, lo, hi, inside=True):
    out = []
    while len(out) < n:
        s = subject(rng)
        if (lo <= s["shoulder_width"] <= hi) == inside:
            out.append(s)
    return out


def to_json(seqs) -> dict:
    r = lambda a: np.round(a, 4).tolist()  # noqa: E731
    return {
        "joints": JOINTS,
        "fps": FPS,
        "sequences": [
            {"motion": s["motion"], "bones": {k: round(float(v), 4) for k, v in s["bones"].items()},
             "truth": r(s["truth"]), "observed": r(s["observed"]), "visibility": r(s["visibility"])}
            for s in seqs
        ],
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=Path("tests/fixtures/ik"))
    parser.add_argument("--train-sequences", type=int, default=4000)
    parser.add_argument("--holdout-sequences", type=int, default=60)
    parser.add_argument("--sweep-sequences", type=int, default=1333, help="range-of-motion sweeps added to train")
    parser.add_argument("--broad-sequences", type=int, default=2000,
                        help="broad sequences (every joint's whole range, turned bodies) added to train")
    parser.add_argument("--calibration-sequences", type=int, default=120,
                        help="sequences of the calibration slice (seed + 3; not committed, not a hold-out)")
    parser.add_argument("--calibration-only", action="store_true",
                        help="write only calibration.json (the other splits take minutes)")
    parser.add_argument("--seed", type=int, default=4)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    widths = np.array([subject(rng)["shoulder_width"] for _ in range(20000)])
    lo, hi = np.percentile(widths, [10, 90])
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.calibration_only:
        write_splits(args, rng, lo, hi)
    # Issue 17: a calibration slice from a fourth seed, after everything above (so nothing
    # before changed): what `expected_error_m` is fitted on (`posebridge ik-eval
    # --calibrate`), so that neither generator's hold-outs choose it. Its bodies are the
    # whole population, its motions the training motions and the broad sampler.
    cal_rng = np.random.default_rng(args.seed + 3)
    motions = TRAIN_MOTIONS + [BROAD]
    cal = [sequence(cal_rng, subject(cal_rng), motions[i % len(motions)]) for i in range(args.calibration_sequences)]
    (args.out / "calibration.json").write_text(json.dumps(to_json(cal), separators=(",", ":")))
    print(f"calibration: {len(cal)} sequences × {FRAMES} frames")
    print(f"shoulder-width band for training: {lo:.3f}–{hi:.3f} m")


def write_splits(args, rng, lo, hi) -> None:
    splits = {
        "train": [(s, TRAIN_MOTIONS[i % 3]) for i, s in enumerate(subjects_in_band(rng, args.train_sequences, lo, hi))],
        "holdout_subject": [(s, TRAIN_MOTIONS[i % 3]) for i, s in enumerate(subjects_in_band(rng, args.holdout_sequences, lo, hi, inside=False))],
        "holdout_motion": [(s, HOLDOUT_MOTIONS[i % 2]) for i, s in enumerate(subjects_in_band(rng, args.holdout_sequences, lo, hi))],
    }
    for name, items in splits.items():
        seqs = [sequence(rng, s, m) for s, m in items]
        if name == "train":
            sweep_rng = np.random.default_rng(args.seed + 1)
            seqs += [sequence(sweep_rng, s, SWEEP) for s in subjects_in_band(sweep_rng, args.sweep_sequences, lo, hi)]
            # Issue 17: from a third seed, after everything above, so nothing before changed.
            broad_rng = np.random.default_rng(args.seed + 2)
            seqs += [sequence(broad_rng, s, BROAD) for s in subjects_in_band(broad_rng, args.broad_sequences, lo, hi)]
            np.savez_compressed(args.out / "train.npz",
                                truth=np.stack([s["truth"] for s in seqs]),
                                observed=np.stack([s["observed"] for s in seqs]),
                                visibility=np.stack([s["visibility"] for s in seqs]),
                                bones=np.array([[s["bones"]["upper_arm"], s["bones"]["forearm"]] for s in seqs]))
        else:
            (args.out / f"{name}.json").write_text(json.dumps(to_json(seqs), separators=(",", ":")))
        print(f"{name}: {len(seqs)} sequences × {FRAMES} frames")


if __name__ == "__main__":
    main()
