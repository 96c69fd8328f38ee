#!/usr/bin/env python3
"""Where on its circle each generator puts the elbow (issue 17: why tools/ik_gen2.py defeats
networks trained on tools/ik_data.py).

Given the shoulder, the wrist and the bones, the elbow lies on a circle about the
shoulder-wrist axis; only the swivel angle on that circle is unknown. This prints each data
set's swivel distribution, from the TRUE joints: the angle about the shoulder→wrist axis
from the image-down direction, positive toward the arm's own side (lateral; right arms are
mirrored onto left ones), in 30° bins from −180° (per mille). A fill trained on one
generator learns that generator's distribution as its prior; where another generator puts
elbows the first has (almost) never shown it, the network is confidently wrong.

Usage: python3 tools/ik_swivel_check.py .local/ik_train.npz .local/ik2_train.npz \
           tests/fixtures/ik/holdout_motion.json tests/fixtures/ik2/holdout_single.json
A tools/ik_data.py training split is also shown as its scripted part and its broad part.
"""

import json
import sys

import numpy as np

ARMS = ((0, 2, 4), (1, 3, 5))  # shoulder, elbow, wrist in both generators' joint order
SCRIPTED = 5333  # tools/ik_data.py's train split: scripted motions and sweeps, then broad


def swivel(truth: np.ndarray) -> np.ndarray:
    """Swivel angles (degrees) of both arms of truth [N, 8, 3]."""
    out = []
    for side, (s, e, w) in enumerate(ARMS):
        m = np.array([-1.0, 1.0, 1.0]) if side else np.ones(3)
        S, E, W = truth[:, s] * m, truth[:, e] * m, truth[:, w] * m
        u = W - S
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        down = np.array([0.0, 1.0, 0.0])
        ref = down - u * (u @ down)[:, None]
        ref /= np.maximum(np.linalg.norm(ref, axis=1, keepdims=True), 1e-9)
        q = E - S
        q -= u * (q * u).sum(1, keepdims=True)
        out.append(np.degrees(np.arctan2((q * np.cross(u, ref)).sum(1), (q * ref).sum(1))))
    return np.concatenate(out)


def row(name: str, truth: np.ndarray) -> None:
    h, _ = np.histogram(swivel(truth), bins=12, range=(-180, 180))
    medial = (h[2:5].sum()) / h.sum()
    print(f"{name:44s} " + " ".join(f"{v:4.0f}" for v in 1000 * h / h.sum())
          + f"   −120…−30°: {100 * medial:.0f} %")


def main() -> None:
    print(f"{'set':44s} " + " ".join(f"{b:4d}" for b in range(-180, 180, 30)))
    for path in sys.argv[1:]:
        if path.endswith(".npz"):
            t = np.load(path)["truth"]
            if t.ndim == 4:  # sequences × frames: every 10th frame
                if "ik2" not in path:
                    row(path + " scripted", t[:SCRIPTED, ::10].reshape(-1, 8, 3))
                    row(path + " broad", t[SCRIPTED:, ::10].reshape(-1, 8, 3))
                    continue
                t = t[:, ::10].reshape(-1, 8, 3)
            row(path, t)
        else:
            d = json.load(open(path))
            row(path, np.array([f for s in d["sequences"] for f in s["truth"]]))


if __name__ == "__main__":
    main()
