#!/usr/bin/env python3
"""Train the elbow-estimation MLPs (issue 4) and export them to ONNX.

- `ik_mlp_thesis`: the replica of seed 004's network: shoulder and wrist in (6 values,
  hip-centred world coordinates), hidden layers [12, 24, 12] with softmax activations,
  elbow out (3), MSE, batch 16, learning rate 1.5e-4 (Adam).
- `ik_mlp_posebridge`: ours. Inputs are made translation-invariant and richer: wrist,
  other shoulder, own-side and other hip, and the (possibly occluded) detected elbow, all
  relative to this arm's shoulder, plus the elbow's visibility (16 values); right arms
  mirrored onto left ones (x → −x) so one network serves both; hidden [64, 64] with tanh;
  output the elbow relative to the shoulder. Training adds a copy of every frame with
  its elbows corrupted as occlusion corrupts them, so it learns how far to trust a
  low-visibility detection. At run time its prediction is
  used as the swivel hint of the geometric solver, so the elbow it yields always has the
  person's bone lengths (a prediction constrained to the feasible circle).

Both train on `tools/ik_data.py`'s train split (observed, noisy shoulders/wrists/hips
from frames where they are visible; the true elbow as target). numpy only: the networks
have ~1k and ~5k parameters, and PyPI's Linux PyTorch wheel pulls gigabytes of CUDA
libraries to train them; the maths is the same and the run is seeded and reproducible.

Usage: python3 tools/train_ik_mlp.py --data .local/ik_train.npz --out models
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


def features(obs: np.ndarray, vis: np.ndarray, side: int, ours: bool) -> np.ndarray:
    """Model inputs for one arm. obs: [..., 8, 3], vis: [..., 8]. side 0 = left, 1 = right."""
    s, e, w, other = (obs[..., LS, :], obs[..., LE, :], obs[..., LW, :], obs[..., RS, :]) if side == 0 else \
        (obs[..., RS, :], obs[..., RE, :], obs[..., RW, :], obs[..., LS, :])
    if not ours:
        return np.concatenate([s, w], -1)
    mirror = np.array([-1.0, 1.0, 1.0]) if side == 1 else np.ones(3)
    # For a mirrored right arm the hips swap roles too, so "own-side hip" stays first.
    own_hip, other_hip = (obs[..., LH, :], obs[..., RH, :]) if side == 0 else (obs[..., RH, :], obs[..., LH, :])
    elbow_vis = vis[..., LE if side == 0 else RE][..., None]
    parts = [(w - s) * mirror, (other - s) * mirror, (own_hip - s) * mirror, (other_hip - s) * mirror,
             (e - s) * mirror, elbow_vis]
    return np.concatenate(parts, -1)


def occlude(obs: np.ndarray, vis: np.ndarray, truth: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """Augmentation: copies of the frames with their elbows corrupted the way
    tools/ik_data.py's occlusion episodes corrupt them, so the network learns how far to
    trust a low-visibility detection."""
    obs, vis = obs.copy(), vis.copy()
    for joint in (LE, RE):
        n = obs.shape[:-2]
        drift = -np.sign(truth[..., joint, 0])[..., None] * np.array([1.0, 0.0, 0.0]) * rng.uniform(0.05, 0.2, n)[..., None]
        obs[..., joint, :] += drift + rng.normal(0, 0.03, n + (3,))
        vis[..., joint] = rng.uniform(0.05, 0.4, n)
    return obs, vis


def targets(truth: np.ndarray, side: int, ours: bool) -> np.ndarray:
    s, e = (truth[..., LS, :], truth[..., LE, :]) if side == 0 else (truth[..., RS, :], truth[..., RE, :])
    if not ours:
        return e
    mirror = np.array([-1.0, 1.0, 1.0]) if side == 1 else np.ones(3)
    return (e - s) * mirror


MAX_AGE = 45  # frames (1.5 s at 30 fps): the longest occlusion the generator makes


def sequence_dataset(path: Path, rng) -> tuple[np.ndarray, np.ndarray]:
    """Occluded frames with history: the frame's features (its elbow corrupted as occlusion
    corrupts it), plus the last confident elbow relative to its shoulder, `age` frames
    earlier (1..45), and that age in seconds."""
    d = np.load(path)
    obs, truth, vis = d["observed"], d["truth"], d["visibility"]
    occ_obs, occ_vis = occlude(obs, vis, truth, rng)
    n, frames = obs.shape[:2]
    xs, ys = [], []
    for side in (0, 1):
        s_j, e_j, w_j = (LS, LE, LW) if side == 0 else (RS, RE, RW)
        mirror = np.array([-1.0, 1.0, 1.0]) if side == 1 else np.ones(3)
        age = rng.integers(1, MAX_AGE + 1, (n, frames))
        f = np.arange(frames)[None, :].repeat(n, 0)
        g = np.clip(f - age, 0, None)
        seq = np.arange(n)[:, None].repeat(frames, 1)
        last = (obs[seq, g, e_j] - obs[seq, g, s_j]) * mirror
        ok = (vis[..., s_j] >= 0.5) & (vis[..., w_j] >= 0.5) & (vis[seq, g, e_j] >= 0.5) & (f - age >= 0)
        feats = np.concatenate([features(occ_obs, occ_vis, side, True), last, ((f - g) / 30.0)[..., None]], -1)
        xs.append(feats[ok])
        ys.append(targets(truth, side, True)[ok])
    x, y = np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)
    order = rng.permutation(len(x))
    return x[order], y[order]


def dataset(path: Path, ours: bool, rng) -> tuple[np.ndarray, np.ndarray]:
    d = np.load(path)
    obs, truth, vis = d["observed"], d["truth"], d["visibility"]
    views = [(obs, vis)]
    if ours:
        views.append(occlude(obs, vis, truth, rng))
    xs, ys = [], []
    for o, v in views:
        for side in (0, 1):
            s_j, w_j = (LS, LW) if side == 0 else (RS, RW)
            ok = (v[..., s_j] >= 0.5) & (v[..., w_j] >= 0.5)
            xs.append(features(o, v, side, ours)[ok])
            ys.append(targets(truth, side, ours)[ok])
    x, y = np.concatenate(xs).astype(np.float32), np.concatenate(ys).astype(np.float32)
    order = rng.permutation(len(x))
    return x[order], y[order]


def softmax(z):
    z = z - z.max(-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(-1, keepdims=True)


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

    def step(self, x, y, lr):
        hs = self.forward(x)
        grad = 2.0 * (hs[-1] - y) / len(x)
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


def train(name, x, y, sizes, activation, batch, lr, epochs, rng):
    n_val = len(x) // 10
    xv, yv, xt, yt = x[:n_val], y[:n_val], x[n_val:], y[n_val:]
    net = Mlp(sizes, activation, rng)
    start = time.time()
    for epoch in range(epochs):
        order = rng.permutation(len(xt))
        for i in range(0, len(xt) - batch + 1, batch):
            idx = order[i:i + batch]
            net.step(xt[idx], yt[idx], lr)
        val = float(np.mean((net.predict(xv) - yv) ** 2))
        print(f"{name} epoch {epoch + 1}/{epochs}: validation MSE {val:.6f} m² "
              f"(RMS elbow error {np.sqrt(val * 3) * 1e3:.1f} mm), {time.time() - start:.0f} s")
    return net, val


def to_onnx(net: Mlp, name: str, n_in: int) -> onnx.ModelProto:
    nodes, inits = [], []
    cur = "input"
    for i, (w, b) in enumerate(zip(net.w, net.b)):
        inits += [numpy_helper.from_array(w, f"w{i}"), numpy_helper.from_array(b, f"b{i}")]
        nodes += [helper.make_node("MatMul", [cur, f"w{i}"], [f"mm{i}"]),
                  helper.make_node("Add", [f"mm{i}", f"b{i}"], [f"z{i}"])]
        cur = f"z{i}"
        if i < len(net.w) - 1:
            op = "Softmax" if net.activation == "softmax" else "Tanh"
            attrs = {"axis": -1} if op == "Softmax" else {}
            nodes.append(helper.make_node(op, [cur], [f"h{i}"], **attrs))
            cur = f"h{i}"
    nodes.append(helper.make_node("Identity", [cur], ["elbow"]))
    graph = helper.make_graph(
        nodes, name,
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["batch", n_in])],
        [helper.make_tensor_value_info("elbow", TensorProto.FLOAT, ["batch", 3])],
        inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="posebridge tools/train_ik_mlp.py")
    model.ir_version = 8
    onnx.checker.check_model(model)
    return model


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data", type=Path, default=Path(".local/ik_train.npz"))
    parser.add_argument("--out", type=Path, default=Path("models"))
    parser.add_argument("--seed", type=int, default=4)
    parser.add_argument("--thesis-samples", type=int, default=200_000)
    parser.add_argument("--thesis-epochs", type=int, default=3)
    parser.add_argument("--epochs", type=int, default=12)
    args = parser.parse_args()
    manifest_path = args.out / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    data_sha = hashlib.sha256(args.data.read_bytes()).hexdigest()
    specs = [
        ("ik_mlp_thesis", False, [6, 12, 24, 12, 3], "softmax", 16, 1.5e-4, args.thesis_epochs, args.thesis_samples,
         "shoulder xyz, wrist xyz (hip-centred world metres)", "elbow xyz (hip-centred world metres)"),
        ("ik_mlp_posebridge", True, [16, 64, 64, 3], "tanh", 256, 1e-3, args.epochs, None,
         "wrist, other shoulder, own-side hip, other hip, detected elbow, each minus this shoulder (metres), "
         "then the elbow's visibility; right arms mirrored in x",
         "elbow minus shoulder (metres, mirrored back for right arms); used as the geometric solver's swivel hint"),
    ]
    specs.append(
        ("ik_mlp_posebridge_seq", "sequence", [20, 64, 64, 3], "tanh", 256, 1e-3, args.epochs, None,
         "the 16 inputs of ik_mlp_posebridge, then the last confident elbow minus its shoulder (mirrored) and its "
         "age in seconds; for streams",
         "elbow minus shoulder (metres, mirrored back for right arms)"))
    for name, ours, sizes, act, batch, lr, epochs, limit, inputs, output in specs:
        rng = np.random.default_rng(args.seed)
        x, y = sequence_dataset(args.data, rng) if ours == "sequence" else dataset(args.data, ours, rng)
        if limit:
            x, y = x[:limit], y[:limit]
        net, val = train(name, x, y, sizes, act, batch, lr, epochs, rng)
        model = to_onnx(net, name, sizes[0])
        data = model.SerializeToString()
        (args.out / f"{name}.onnx").write_bytes(data)
        manifest["models"][name] = {
            "file": f"{name}.onnx",
            "sha256": hashlib.sha256(data).hexdigest(),
            "bytes": len(data),
            "source": {
                "trained_by": "tools/train_ik_mlp.py",
                "seed": args.seed,
                "data": f"tools/ik_data.py train split (sha256 {data_sha})",
                "samples": len(x),
                "epochs": epochs,
                "batch": batch,
                "learning_rate": lr,
                "hidden": sizes[1:-1],
                "activation": act,
                "validation_mse_m2": val,
            },
            "inputs": [{"name": "input", "shape": ["batch", sizes[0]]}],
            "outputs": [{"name": "elbow", "shape": ["batch", 3], "role": "elbow"}],
            "normalisation": {"inputs": inputs, "output": output},
            "licence": "Apache-2.0",
        }
        print(f"wrote {name}.onnx ({len(data)} bytes)")
    manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
