#!/usr/bin/env python3
"""Train the elbow-estimation MLPs (issue 4) and export them to ONNX.

- `ik_mlp_thesis`: the replica of seed 004's network: shoulder and wrist in (6 values,
  hip-centred world coordinates), hidden layers [12, 24, 12] with softmax activations,
  elbow out (3), MSE, batch 16, learning rate 1.5e-4 (Adam, fixed, as the thesis kept it).
- `ik_mlp_posebridge`: ours, for single frames (17 inputs, see `frame_features`). The
  inputs are translation- and scale-invariant: joints relative to this arm's shoulder
  over the observed shoulder width, so one network serves small and large bodies; right
  arms are mirrored onto left ones. It also reads the other shoulder, both hips and the
  (possibly occluded) detected elbow with its visibility, and it learns from an
  occlusion-corrupted copy of every frame how far to trust such a detection. Its target
  is the true elbow minus the *observed* shoulder, since that is what the service adds
  the prediction to. Hidden [128, 128], tanh; Adam with the rate halved three times, on
  the mean Euclidean error (the evaluation's metric) rather than MSE.
- `ik_mlp_posebridge_seq`: ours, for streams (29 inputs, see `sequence_features`): the
  frame inputs plus the last confident elbow and wrist, the detector's offset at the
  start of the occlusion, the calibrated bones and the age. It trains on occlusion
  episodes cut into the training sequences, each with one drift throughout.

Issue 17's second round added `--swivel-share` (served: 0.3; `place_swivels`), and, tried and
not served, `--broad-occlusion`, `--from-sequence` and `--members` (an ensemble exported as one
graph with the same four outputs); docs/ik.md has what each did on both generators.

All train on `tools/ik_data.py`'s train split (observed, noisy joints; the true elbow as
target). numpy only: the networks have 1k–20k parameters, and PyPI's Linux PyTorch wheel
pulls gigabytes of CUDA libraries to train them; the maths is the same, and every run is
seeded and reproducible.

Usage: python3 tools/train_ik_mlp.py --data .local/ik_train.npz --out models [--only NAME ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

LS, RS, LE, RE, LW, RW, LH, RH = range(8)
# Per side: shoulder, elbow, wrist, other shoulder, own-side hip, other hip. A mirrored
# right arm swaps the hips too, so "own-side hip" stays first.
ARM = {0: (LS, LE, LW, RS, LH, RH), 1: (RS, RE, RW, LS, RH, LH)}
FPS = 30.0
MAX_AGE = 45  # frames (1.5 s at 30 fps): the longest occlusion the generator makes
EPISODES_PER_ARM = 4  # synthetic occlusion episodes per training arm (sequence model)
CALIBRATION_WINDOW = 60  # frames, as the service's BoneCalibrator in evaluation
MIN_CALIBRATION_FRAMES = 5  # BoneCalibrator::MIN_FRAMES


def mirror(side: int) -> np.ndarray:
    return np.array([-1.0, 1.0, 1.0]) if side == 1 else np.ones(3)


def width(obs: np.ndarray) -> np.ndarray:
    """Observed shoulder width [..., 1]: the scale every length is divided by, so that one
    network serves small and large bodies alike."""
    return np.linalg.norm(obs[..., LS, :] - obs[..., RS, :], axis=-1)[..., None]


def relative(obs: np.ndarray, joint: int, side: int) -> np.ndarray:
    """A joint minus this arm's shoulder, mirrored for right arms (metres)."""
    return (obs[..., joint, :] - obs[..., ARM[side][0], :]) * mirror(side)


def thesis_features(obs: np.ndarray, side: int) -> np.ndarray:
    s, _, w = ARM[side][:3]
    return np.concatenate([obs[..., s, :], obs[..., w, :]], -1)


def frame_features(obs: np.ndarray, vis: np.ndarray, side: int, given: np.ndarray) -> np.ndarray:
    """ik_mlp_posebridge's 20 inputs: wrist, other shoulder, own-side hip, other hip and the
    detected elbow, each relative to this shoulder, mirrored, over the shoulder width;
    the elbow's visibility; the shoulder width in metres; the client's bones (upper arm,
    forearm) over the width and 1, or 0, 0, 0 when none were given (`given` [..., 3])."""
    _, e, w, other, hip, other_hip = ARM[side]
    sc = width(obs)
    parts = [relative(obs, j, side) / sc for j in (w, other, hip, other_hip, e)]
    bones = np.concatenate([given[..., :2] / sc, given[..., 2:]], -1)
    return np.concatenate(parts + [vis[..., e][..., None], sc, bones], -1)


GIVEN_BONES_SHARE = 0.5  # of training rows whose client sent the true bones


def given_bones(bones: np.ndarray, shape: tuple, rng) -> np.ndarray:
    """[..., 3]: the true bones (1 % measurement noise) and a 1 for about half the rows,
    zeros for the rest, so one network serves requests with and without `bones`."""
    b = np.broadcast_to(bones, shape + (2,)) * (1 + rng.normal(0, 0.01, shape + (2,)))
    flag = (rng.random(shape) < GIVEN_BONES_SHARE)[..., None]
    return np.concatenate([b, np.ones(shape + (1,))], -1) * flag


def sequence_features(frame: np.ndarray, sc: np.ndarray, last_elbow: np.ndarray, last_wrist: np.ndarray,
                      onset: np.ndarray, bones: np.ndarray, age_s: np.ndarray) -> np.ndarray:
    """ik_mlp_posebridge_seq's 29 inputs: the 17 frame inputs; the last confident elbow and
    wrist relative to their shoulder; the detected elbow at the occlusion's first frame
    minus that last confident elbow (the detector's bias during this occlusion, plus one
    frame of motion); the calibrated upper arm and forearm; all lengths mirrored and over
    the current shoulder width; then the age of the confident frame in seconds."""
    return np.concatenate([frame, last_elbow / sc, last_wrist / sc, onset / sc, bones / sc, age_s[..., None]], -1)


def target(truth: np.ndarray, obs: np.ndarray, side: int) -> np.ndarray:
    """The true elbow minus the *observed* shoulder, mirrored, over the shoulder width: the
    service adds the prediction to the observed shoulder, so the network must absorb that
    shoulder's noise too (trained against the true shoulder it cannot)."""
    s, e = ARM[side][:2]
    return (truth[..., e, :] - obs[..., s, :]) * mirror(side) / width(obs)


ISOTROPIC_SHARE = 0.5  # of corrupted detections that carry isotropic noise instead of a drift
ISOTROPIC_SIGMA = (0.02, 0.3)  # metres, per axis
# Issue 17, second round: of the drifts, this share goes in a random direction (away from
# the body as often as toward it) by 5-30 cm, and this share is a stale detection (the
# detector froze: the elbow of 0.1-1.5 s earlier, when the sequence has it).
ANY_DIRECTION_SHARE = 0.35
STALE_SHARE = 0.15


def occlusion_drift(truth_x: np.ndarray, rng, magnitude=None, isotropic=None, broad=False) -> np.ndarray:
    """An occluded detection's error. Half are tools/ik_data.py's own (a drift of 5–20 cm
    toward the body's centre line plus 3 cm of noise per axis); the other half noise of
    an unknown scale (2–30 cm per axis) in no particular direction: a detector other than
    the generator's, whose detection says more or less where the elbow is. The network
    cannot tell the two apart and learns how much a detection is worth on average, down to
    nothing (then the swivel is unknown and it falls back to what the geometry gives).
    `magnitude` and `isotropic` fix the drift and the kind for a whole episode. `broad`
    (issue 17's second round) sends `ANY_DIRECTION_SHARE` of the drifts in a random
    direction by 5-30 cm instead of toward the centre line."""
    n = truth_x.shape
    m = rng.uniform(0.05, 0.2, n) if magnitude is None else magnitude
    iso = rng.random(n) < ISOTROPIC_SHARE if isotropic is None else np.full(n, isotropic)
    sigma = rng.uniform(*ISOTROPIC_SIGMA, n) if isotropic is None else np.full(n, rng.uniform(*ISOTROPIC_SIGMA))
    drift = -np.sign(truth_x)[..., None] * np.array([1.0, 0.0, 0.0]) * np.asarray(m)[..., None] + rng.normal(0, 0.03, n + (3,))
    if broad:
        if magnitude is None:
            way = rng.normal(0, 1, n + (3,))
            far = rng.uniform(0.05, 0.3, n)
            anywhere = rng.random(n) < ANY_DIRECTION_SHARE
        else:  # one direction for the whole episode
            way = np.broadcast_to(rng.normal(0, 1, 3), n + (3,))
            far = np.full(n, rng.uniform(0.05, 0.3))
            anywhere = np.full(n, rng.random() < ANY_DIRECTION_SHARE)
        way = way / np.linalg.norm(way, axis=-1, keepdims=True)
        drift = np.where(anywhere[..., None], way * far[..., None] + rng.normal(0, 0.02, n + (3,)), drift)
    return np.where(iso[..., None], rng.normal(0, 1, n + (3,)) * sigma[..., None], drift)


def occlude(obs: np.ndarray, vis: np.ndarray, truth: np.ndarray, rng, broad=False) -> tuple[np.ndarray, np.ndarray]:
    """Augmentation: copies of the frames (sequences × frames × joints × 3) with their
    elbows corrupted as occlusion corrupts them, so the network learns how far to trust a
    low-visibility detection. `broad` adds drifts in any direction and, for
    `STALE_SHARE` of the frames, a detector frozen 3-45 frames earlier."""
    fresh = obs
    obs, vis = obs.copy(), vis.copy()
    for joint in (LE, RE):
        obs[..., joint, :] += occlusion_drift(truth[..., joint, 0], rng, broad=broad)
        vis[..., joint] = rng.uniform(0.0, 0.45, obs.shape[:-2])
        if broad:
            n, frames = obs.shape[:2]
            earlier = np.maximum(np.arange(frames)[None, :] - rng.integers(3, 46, (n, frames)), 0)
            stale = fresh[np.arange(n)[:, None], earlier, joint]
            obs[..., joint, :] = np.where((rng.random((n, frames)) < STALE_SHARE)[..., None], stale, obs[..., joint, :])
    return obs, vis


def calibrated_bones(obs: np.ndarray, vis: np.ndarray, side: int, upto: int) -> np.ndarray | None:
    """Median upper arm and forearm over the last confident frames before `upto`; None
    before five such frames, as the service's BoneCalibrator."""
    s, e, w = ARM[side][:3]
    ok = (vis[:upto, s] >= 0.5) & (vis[:upto, e] >= 0.5) & (vis[:upto, w] >= 0.5)
    idx = np.nonzero(ok)[0][-CALIBRATION_WINDOW:]
    if len(idx) < MIN_CALIBRATION_FRAMES:
        return None
    return np.array([np.median(np.linalg.norm(obs[idx, e] - obs[idx, s], axis=-1)),
                     np.median(np.linalg.norm(obs[idx, w] - obs[idx, e], axis=-1))])


def sequence_dataset(obs, truth, vis, bones_true, rng, broad=False) -> tuple[np.ndarray, np.ndarray]:
    """Occlusion episodes cut into the training sequences where the elbow was visible: each
    has one drift throughout (as the generator's do), starts after a confident frame, and
    lasts 9–45 frames. Every frame of it is a sample with that history. `broad`: drifts in
    any direction too, and `STALE_SHARE` of the episodes a detector frozen at the last
    confident elbow."""
    n_seq, frames = obs.shape[:2]
    xs, ys = [], []
    for side in (0, 1):
        s, e, w = ARM[side][:3]
        for _ in range(EPISODES_PER_ARM):
            for n in range(n_seq):
                length = int(rng.integers(9, MAX_AGE + 1))
                start = int(rng.integers(1, frames - length + 1))
                g = start - 1
                if min(vis[n, g, s], vis[n, g, e], vis[n, g, w]) < 0.5:
                    continue
                bones = calibrated_bones(obs[n], vis[n], side, start)
                if bones is None:
                    continue
                span = np.arange(start, start + length)
                usable = (vis[n, span, s] >= 0.5) & (vis[n, span, w] >= 0.5) & (vis[n, span, e] >= 0.5)
                o, v = obs[n, span].copy(), vis[n, span].copy()
                if broad and rng.random() < STALE_SHARE:
                    o[:, e] = obs[n, g, e]
                else:
                    o[:, e] += occlusion_drift(truth[n, span, e, 0], rng, rng.uniform(0.05, 0.2),
                                               bool(rng.random() < ISOTROPIC_SHARE), broad)
                v[:, e] = rng.uniform(0.0, 0.45, length)
                last_e, last_w = relative(obs[n, g], e, side), relative(obs[n, g], w, side)
                onset = relative(o[0], e, side) - last_e
                rep = lambda a: np.tile(a, (length, 1))  # noqa: E731
                given = rep(given_bones(bones_true[n], (), rng))
                x = sequence_features(frame_features(o, v, side, given), width(o), rep(last_e), rep(last_w),
                                      rep(onset), rep(bones), (span - g) / FPS)
                xs.append(x[usable])
                ys.append(target(truth[n, span], o, side)[usable])
    x, y = np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)
    order = rng.permutation(len(x))
    return x[order], y[order]


def frame_dataset(obs, truth, vis, bones_true, ours: bool, rng, broad=False) -> tuple[np.ndarray, np.ndarray]:
    """Frames with a visible shoulder and wrist. posebridge's model also gets an
    occlusion-corrupted copy of every frame; the thesis replica gets the frames as they are."""
    views = [(obs, vis)] + ([occlude(obs, vis, truth, rng, broad)] if ours else [])
    xs, ys = [], []
    for o, v in views:
        for side in (0, 1):
            s, e, w = ARM[side][:3]
            ok = (v[..., s] >= 0.5) & (v[..., w] >= 0.5)
            if ours:
                given = given_bones(bones_true[:, None, :], v.shape[:2], rng)
                xs.append(frame_features(o, v, side, given)[ok])
                ys.append(target(truth, o, side)[ok])
            else:
                xs.append(thesis_features(o, side)[ok])
                ys.append(truth[..., e, :][ok])
    x, y = np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)
    order = rng.permutation(len(x))
    return x[order], y[order]


def place_shoulders(obs, truth, share: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Augmentation (issue 17): a detector's shoulder landmark is not the acromion that
    ANSUR's biacromial breadth measures; where it sits (joint centre, acromion, clothing)
    moves it by centimetres. For `share` of the sequences both arms move along the shoulder
    line, narrowing or widening the shoulders by a factor 0.75–1.1 while the bones stay, so
    the networks do not read arm length off the shoulder width alone."""
    if share <= 0:
        return obs, truth
    obs, truth = obs.copy(), truth.copy()
    n = obs.shape[0]
    k = np.where(rng.random(n) < share, rng.uniform(0.75, 1.1, n), 1.0)[:, None, None]
    line = truth[:, :, LS] - truth[:, :, RS]  # (n, frames, 3)
    delta = (k - 1.0) * line / 2.0
    for arr in (obs, truth):
        for j in (LS, LE, LW):
            arr[:, :, j] += delta
        for j in (RS, RE, RW):
            arr[:, :, j] -= delta
    return obs, truth


def rotate_about(v: np.ndarray, axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rodrigues: vectors v [..., 3] turned by `angle` [...] about unit `axis` [..., 3]."""
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    return v * c + np.cross(axis, v) * s + axis * (axis * v).sum(-1, keepdims=True) * (1 - c)


def place_swivels(obs, truth, share: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Augmentation (issue 17, second round): for `share` of the sequences each arm's elbow
    is turned about its shoulder–wrist axis by one angle (uniform, the whole sequence), and
    its observation moves with it. Shoulder, wrist and bones stay, so every frame is still
    a two-bone arm; only where on its circle the elbow sits changes. Both generators'
    samplers put the swivel where their own joint-angle assumptions do, and they disagree
    (docs/ik.md); this teaches the network how little a pose prior says about the swivel."""
    if share <= 0:
        return obs, truth
    obs, truth = obs.copy(), truth.copy()
    n = obs.shape[0]
    for s, e, w in ((LS, LE, LW), (RS, RE, RW)):
        angle = np.where(rng.random(n) < share, rng.uniform(-np.pi, np.pi, n), 0.0)[:, None]
        axis = truth[:, :, w] - truth[:, :, s]
        axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-6)
        turned = truth[:, :, s] + rotate_about(truth[:, :, e] - truth[:, :, s], axis, np.broadcast_to(angle, axis.shape[:2]))
        obs[:, :, e] += turned - truth[:, :, e]
        truth[:, :, e] = turned
    return obs, truth


def softmax(z):
    z = z - z.max(-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(-1, keepdims=True)


ERROR_WEIGHT = 1.0  # of the error head's loss against the elbow's


def expected_error_report(net, xv, yv, metres) -> str:
    """Validation: the elbow's mean error and the error head's mean prediction (mm), and
    observed over predicted by quintile of the prediction."""
    out = net.predict(xv)
    if out.shape[1] < 4:
        return ""
    d = np.linalg.norm(out[:, :3] - yv, axis=-1) * np.ravel(metres)
    pred = out[:, 3] * np.ravel(metres)
    q = np.quantile(pred, [0.2, 0.4, 0.6, 0.8])
    bins = np.digitize(pred, q)
    ratios = [d[bins == k].mean() / max(pred[bins == k].mean(), 1e-6) for k in range(5)]
    return (f", mean {d.mean() * 1e3:.1f} mm, expected {pred.mean() * 1e3:.1f} mm, observed/expected by quintile "
            + " ".join(f"{r:.2f}" for r in ratios))


class Mlp:
    def __init__(self, sizes, activation, rng):
        self.activation = activation
        self.w = [rng.normal(0, np.sqrt(1.0 / a), (a, b)).astype(np.float32) for a, b in zip(sizes, sizes[1:])]
        self.b = [np.zeros(b, np.float32) for b in sizes[1:]]
        self.m = [np.zeros_like(p) for p in self.w + self.b]
        self.v = [np.zeros_like(p) for p in self.w + self.b]
        self.t = 0

    def act(self, z):
        return softmax(z) if self.activation == "softmax" else np.tanh(z)

    def forward(self, x):
        hs = [x]
        for i, (w, b) in enumerate(zip(self.w, self.b)):
            z = hs[-1] @ w + b
            hs.append(z if i == len(self.w) - 1 else self.act(z))
        return hs

    def step(self, x, y, lr, loss="mse"):
        hs = self.forward(x)
        if loss == "mse":
            grad = 2.0 * (hs[-1] - y) / len(x)
        else:  # "distance": the mean Euclidean error, the evaluation's own metric
            diff = hs[-1][:, :3] - y
            dist = np.linalg.norm(diff, axis=-1, keepdims=True)
            grad = diff / np.maximum(dist, 1e-3) / len(x)
            if hs[-1].shape[1] == 4:
                # The error head: a squared loss against this row's distance (not
                # differentiated through), so it learns the expected error given the inputs.
                grad = np.concatenate([grad, ERROR_WEIGHT * 2.0 * (hs[-1][:, 3:] - dist) / len(x)], -1)
        grads_w, grads_b = [], []
        for i in reversed(range(len(self.w))):
            grads_w.insert(0, hs[i].T @ grad)
            grads_b.insert(0, grad.sum(0))
            if i == 0:
                break
            g = grad @ self.w[i].T
            h = hs[i]
            if self.activation == "softmax":
                grad = h * (g - (g * h).sum(-1, keepdims=True))
            else:
                grad = g * (1.0 - h * h)
        self.t += 1
        params = self.w + self.b
        for k, (p, g) in enumerate(zip(params, grads_w + grads_b)):
            self.m[k] = 0.9 * self.m[k] + 0.1 * g
            self.v[k] = 0.999 * self.v[k] + 0.001 * g * g
            mh = self.m[k] / (1 - 0.9**self.t)
            vh = self.v[k] / (1 - 0.999**self.t)
            p -= lr * mh / (np.sqrt(vh) + 1e-8)

    def predict(self, x):
        return self.forward(x)[-1]


def train(name, x, y, sizes, activation, batch, lr, epochs, rng, scale_column=None, decay=False, loss="mse"):
    """Adam on `loss` ("mse", or "distance": the mean Euclidean error); 10 % held out for
    validation, reported as MSE in metres (outputs are multiplied back by the shoulder
    width in `scale_column` when the model is scaled). `decay` halves the learning rate
    at 50, 75 and 90 % of the epochs."""
    n_val = len(x) // 10
    xv, yv, xt, yt = x[:n_val], y[:n_val], x[n_val:], y[n_val:]
    metres = xv[:, scale_column:scale_column + 1] if scale_column is not None else 1.0
    net = Mlp(sizes, activation, rng)
    start = time.time()
    for epoch in range(epochs):
        rate = lr * (0.5 ** sum(epoch >= f * epochs for f in (0.5, 0.75, 0.9)) if decay else 1.0)
        order = rng.permutation(len(xt))
        for i in range(0, len(xt) - batch + 1, batch):
            idx = order[i:i + batch]
            net.step(xt[idx], yt[idx], rate, loss)
        val = float(np.mean(((net.predict(xv)[:, :3] - yv) * metres) ** 2))
        print(f"{name} epoch {epoch + 1}/{epochs}: validation MSE {val:.6f} m² "
              f"(RMS elbow error {np.sqrt(val * 3) * 1e3:.1f} mm{expected_error_report(net, xv, yv, metres)}), "
              f"{time.time() - start:.0f} s", flush=True)
    return net, val


def mlp_nodes(net: Mlp, prefix: str, nodes: list, inits: list) -> str:
    """Appends `net`'s MatMul/Add/activation nodes (from "input", every name prefixed) and
    its weights; returns the name of its output."""
    cur = "input"
    for i, (w, b) in enumerate(zip(net.w, net.b)):
        inits += [numpy_helper.from_array(w, f"{prefix}w{i}"), numpy_helper.from_array(b, f"{prefix}b{i}")]
        nodes += [helper.make_node("MatMul", [cur, f"{prefix}w{i}"], [f"{prefix}mm{i}"]),
                  helper.make_node("Add", [f"{prefix}mm{i}", f"{prefix}b{i}"], [f"{prefix}z{i}"])]
        cur = f"{prefix}z{i}"
        if i < len(net.w) - 1:
            op = "Softmax" if net.activation == "softmax" else "Tanh"
            attrs = {"axis": -1} if op == "Softmax" else {}
            nodes.append(helper.make_node(op, [cur], [f"{prefix}h{i}"], **attrs))
            cur = f"{prefix}h{i}"
    return cur


def to_onnx(net: Mlp, name: str, n_in: int, n_out: int) -> onnx.ModelProto:
    nodes, inits = [], []
    cur = mlp_nodes(net, "", nodes, inits)
    nodes.append(helper.make_node("Identity", [cur], ["elbow"]))
    graph = helper.make_graph(
        nodes, name,
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["batch", n_in])],
        [helper.make_tensor_value_info("elbow", TensorProto.FLOAT, ["batch", n_out])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="posebridge tools/train_ik_mlp.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


class Ensemble:
    """K members whose elbows are averaged; the expected error combines the members' mean
    error head with their disagreement: √(head² + c·spread²), spread² the members' mean
    squared distance from their mean elbow. Out of distribution the heads are confidently
    wrong, but members trained from other seeds on other rows disagree there more than on
    what they have seen (issue 17). Exported as one graph, so the batcher runs it in one
    call and the service reads the same 4 outputs as from one network."""

    def __init__(self, members: list, spread_weight: float):
        self.members, self.c = members, spread_weight

    def predict(self, x):
        ys = np.stack([m.predict(x) for m in self.members], 1)  # (n, K, 4)
        mean = ys.mean(1)
        spread2 = ((ys[..., :3] - mean[:, None, :3]) ** 2).sum(-1).mean(1)
        err = np.sqrt(mean[:, 3] ** 2 + self.c * spread2)
        return np.concatenate([mean[:, :3], err[:, None]], -1)


def ensemble_to_onnx(ens: Ensemble, name: str, n_in: int) -> onnx.ModelProto:
    """[`Ensemble.predict`] as one ONNX graph (MatMul/Add/Tanh per member, then Concat,
    Reshape, ReduceMean, Mul, Sqrt): input [batch, n_in], output `elbow` [batch, 4]."""
    k = len(ens.members)
    nodes, inits = [], []
    heads = [mlp_nodes(net, f"m{j}_", nodes, inits) for j, net in enumerate(ens.members)]
    consts = {
        "shape_k4": np.array([-1, k, 4], np.int64),
        "mask_xyz": np.array([1, 1, 1, 0], np.float32),
        "pick_xyz": np.eye(4, 3, dtype=np.float32),
        "pick_err": np.array([[0], [0], [0], [1]], np.float32),
        "spread_weight": np.array([ens.c], np.float32),
        "axis_xyz": np.array([2], np.int64),
    }
    inits += [numpy_helper.from_array(v, n) for n, v in consts.items()]
    nodes += [
        helper.make_node("Concat", heads, ["all"], axis=1),
        helper.make_node("Reshape", ["all", "shape_k4"], ["members"]),
        helper.make_node("ReduceMean", ["members"], ["mean_k"], axes=[1], keepdims=1),
        helper.make_node("Sub", ["members", "mean_k"], ["dev"]),
        helper.make_node("Mul", ["dev", "dev"], ["dev2"]),
        helper.make_node("Mul", ["dev2", "mask_xyz"], ["dev2_xyz"]),
        helper.make_node("ReduceSum", ["dev2_xyz", "axis_xyz"], ["dist2"], keepdims=0),
        helper.make_node("ReduceMean", ["dist2"], ["spread2"], axes=[1], keepdims=1),
        helper.make_node("ReduceMean", ["members"], ["mean"], axes=[1], keepdims=0),
        helper.make_node("MatMul", ["mean", "pick_xyz"], ["xyz"]),
        helper.make_node("MatMul", ["mean", "pick_err"], ["head"]),
        helper.make_node("Mul", ["head", "head"], ["head2"]),
        helper.make_node("Mul", ["spread2", "spread_weight"], ["spread2_w"]),
        helper.make_node("Add", ["head2", "spread2_w"], ["err2"]),
        helper.make_node("Sqrt", ["err2"], ["err"]),
        helper.make_node("Concat", ["xyz", "err"], ["elbow"], axis=1),
    ]
    graph = helper.make_graph(
        nodes, name,
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["batch", n_in])],
        [helper.make_tensor_value_info("elbow", TensorProto.FLOAT, ["batch", 4])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="posebridge tools/train_ik_mlp.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


FRAME_INPUTS = 20
SEQUENCE_INPUTS = FRAME_INPUTS + 12
WIDTH_COLUMN = 16  # the shoulder width in metres, in both networks' inputs


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, default=Path(".local/ik_train.npz"))
    parser.add_argument("--out", type=Path, default=Path("models"))
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--thesis-samples", type=int, default=200_000)
    parser.add_argument("--thesis-epochs", type=int, default=3)
    parser.add_argument("--thesis-sequences", type=int, default=5333,
                        help="the replica trains on the first N training sequences: the scripted motions and "
                             "sweeps, without issue 17's broad sequences, as the thesis's own data has none")
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--batch", type=int, default=1024, help="posebridge's networks' batch")
    parser.add_argument("--lr", type=float, default=2e-3, help="posebridge's networks' first learning rate")
    parser.add_argument("--max-samples", type=int, default=600_000,
                        help="rows posebridge's networks train on (a seeded subset), so training takes minutes")
    parser.add_argument("--only", nargs="*", help="train only these models")
    parser.add_argument("--hidden", type=int, default=128, help="width of posebridge's two hidden layers")
    parser.add_argument("--members", type=int, default=1,
                        help="posebridge's networks as an ensemble of this many members (one graph)")
    parser.add_argument("--spread-weight", type=float, default=4.0,
                        help="c in the ensemble's expected error √(head² + c·spread²)")
    parser.add_argument("--from-sequence", type=int, default=0,
                        help="posebridge's networks train on the training sequences from this one on "
                             "(5333: issue 17's broad sampler only)")
    parser.add_argument("--swivel-share", type=float, default=0.0,
                        help="share of sequences whose elbows turn about the shoulder-wrist axis (place_swivels)")
    parser.add_argument("--broad-occlusion", action="store_true",
                        help="occluded detections also drift in any direction and freeze (issue 17)")
    parser.add_argument("--shoulder-placement", type=float, default=0.5,
                        help="share of sequences whose shoulders move along the shoulder line (place_shoulders)")
    args = parser.parse_args()
    manifest_path = args.out / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    data_sha = hashlib.sha256(args.data.read_bytes()).hexdigest()
    d = np.load(args.data)
    obs, truth, vis, bones_true = d["observed"], d["truth"], d["visibility"], d["bones"]
    frame_inputs = ("wrist, other shoulder, own-side hip, other hip, detected elbow, each minus this shoulder, "
                    "mirrored in x for right arms, over the observed shoulder width; the elbow's visibility; "
                    "the shoulder width (metres); the given upper arm and forearm over the width and 1, or 0, 0, 0")
    output = ("elbow minus the observed shoulder over the shoulder width (mirrored in x for right arms); "
              "the expected distance of that elbow from the truth, over the width")
    specs = [
        ("ik_mlp_thesis", "thesis", [6, 12, 24, 12, 3], "softmax", 16, 1.5e-4, args.thesis_epochs,
         "shoulder xyz, wrist xyz (hip-centred world metres)", "elbow xyz (hip-centred world metres)"),
        ("ik_mlp_posebridge", "frame", [FRAME_INPUTS, args.hidden, args.hidden, 4], "tanh", args.batch, args.lr, args.epochs,
         frame_inputs, output),
        ("ik_mlp_posebridge_seq", "sequence", [SEQUENCE_INPUTS, args.hidden, args.hidden, 4], "tanh", args.batch, args.lr, args.epochs,
         f"the {FRAME_INPUTS} inputs of ik_mlp_posebridge; the last confident elbow and wrist minus their shoulder; "
         "the detected elbow at the occlusion's first frame minus that last confident elbow; the calibrated upper "
         "arm and forearm; all mirrored and over the current shoulder width; the age of the confident frame (s)",
         output),
    ]
    for name, kind, sizes, act, batch, lr, epochs, inputs, out in specs:
        if args.only and name not in args.only:
            continue
        rng = np.random.default_rng(args.seed)
        obs, truth, vis = d["observed"], d["truth"], d["visibility"]
        if kind == "thesis":
            obs, truth, vis, bt = (a[:args.thesis_sequences] for a in (obs, truth, vis, bones_true))
        else:
            obs, truth, vis, bt = (a[args.from_sequence:] for a in (obs, truth, vis, bones_true))
            obs, truth = place_shoulders(obs, truth, args.shoulder_placement, rng)
            obs, truth = place_swivels(obs, truth, args.swivel_share, rng)
        if kind == "sequence":
            x, y = sequence_dataset(obs, truth, vis, bt, rng, args.broad_occlusion)
        else:
            x, y = frame_dataset(obs, truth, vis, bt, kind == "frame", rng, args.broad_occlusion)
        members = 1 if kind == "thesis" else args.members
        if kind == "thesis":
            x, y = x[:args.thesis_samples], y[:args.thesis_samples]
        elif members > 1:
            # The last 5 % are no member's: the ensemble's own validation.
            n_val = len(x) // 20
            xv, yv, x, y = x[-n_val:], y[-n_val:], x[:-n_val], y[:-n_val]
        else:
            x, y = x[:args.max_samples], y[:args.max_samples]  # already shuffled
        assert x.shape[1] == sizes[0], (name, x.shape)
        print(f"{name}: {len(x)} rows", flush=True)
        # The thesis kept a fixed learning rate (a scheduler did worse for it) and MSE; ours
        # decay, and minimise the mean distance that docs/ik.md scores (it also lets the
        # generator's rare 10 cm outliers pull less than a squared loss does).
        thesis = kind == "thesis"
        loss = "mse" if thesis else "distance"
        if members > 1:
            nets = []
            for k in range(members):
                # Each member: its own seed and its own rows.
                mrng = np.random.default_rng(args.seed * 100 + k)
                idx = mrng.choice(len(x), min(args.max_samples, len(x)), replace=False)
                net, _ = train(f"{name}[{k}]", x[idx], y[idx], sizes, act, batch, lr, epochs, mrng,
                               scale_column=WIDTH_COLUMN, decay=True, loss=loss)
                nets.append(net)
            ens = Ensemble(nets, args.spread_weight)
            metres = xv[:, WIDTH_COLUMN:WIDTH_COLUMN + 1]
            val = float(np.mean(((ens.predict(xv)[:, :3] - yv) * metres) ** 2))
            print(f"{name} ensemble of {members}: validation RMS {np.sqrt(val * 3) * 1e3:.1f} mm"
                  f"{expected_error_report(ens, xv, yv, metres)}", flush=True)
            model = ensemble_to_onnx(ens, name, sizes[0])
        else:
            net, val = train(name, x, y, sizes, act, batch, lr, epochs, rng,
                             scale_column=None if thesis else WIDTH_COLUMN, decay=not thesis, loss=loss)
            model = to_onnx(net, name, sizes[0], sizes[-1])
        data = model.SerializeToString()
        (args.out / f"{name}.onnx").write_bytes(data)
        # Read again: another run (`--only` the other model) may have written it meanwhile.
        manifest = json.loads(manifest_path.read_text())
        manifest["models"][name] = {
            "file": f"{name}.onnx",
            "sha256": hashlib.sha256(data).hexdigest(),
            "bytes": len(data),
            "source": {
                "trained_by": "tools/train_ik_mlp.py",
                "seed": args.seed,
                "data": f"tools/ik_data.py train split (sha256 {data_sha})",
                "samples": min(len(x), args.max_samples) if members > 1 else len(x),
                "shoulder_placement_share": 0.0 if thesis else args.shoulder_placement,
                "epochs": epochs,
                "batch": batch,
                "learning_rate": lr,
                "learning_rate_schedule": "fixed" if thesis else "halved at 50, 75 and 90 % of the epochs",
                "loss": "mean squared error" if thesis else "mean Euclidean distance",
                "hidden": sizes[1:-1],
                "members": members,
                "spread_weight": args.spread_weight if members > 1 else None,
                "broad_occlusion": bool(args.broad_occlusion) and not thesis,
                "swivel_share": 0.0 if thesis else args.swivel_share,
                "activation": act,
                "validation_mse_m2": val,
            },
            "inputs": [{"name": "input", "shape": ["batch", sizes[0]]}],
            "outputs": [{"name": "elbow", "shape": ["batch", sizes[-1]], "role": "elbow"}],
            "normalisation": {"inputs": inputs, "output": out},
            "licence": "Apache-2.0",
        }
        print(f"wrote {name}.onnx ({len(data)} bytes)")
        manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
