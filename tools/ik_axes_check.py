#!/usr/bin/env python3
"""Which way the elbows bend in IK hold-out sets (issue 17's axis check).

For each set and arm: where a hanging arm (upper arm within ~25° of straight down) has its
elbow bent more than 45°, the forearm's mean direction (z, x); and where the upper arm is
horizontal and in front (neither up/down nor sideways), its mean z. In MediaPipe's world
axes (x to the image's right, y down, z away from the camera) a person facing the camera
flexes the arm forward to −z, and at neutral humeral rotation the elbow bends the forearm
forward too, so both z means are negative. Agreeing signs in one set and between
generators are what matter; a forearm bending against the flexion is an anatomy bug.

Usage: python3 tools/ik_axes_check.py tests/fixtures/ik/holdout_motion.json tests/fixtures/ik2/holdout_seq.json
"""

import json
import sys

import numpy as np


def check(path: str) -> None:
    d = json.load(open(path))
    truth = np.concatenate([np.array(s["truth"]) for s in d["sequences"]])
    for side, (s, e, w) in (("left", (0, 2, 4)), ("right", (1, 3, 5))):
        u = truth[:, e] - truth[:, s]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        f = truth[:, w] - truth[:, e]
        f /= np.linalg.norm(f, axis=1, keepdims=True)
        hanging = (u[:, 1] > 0.9) & ((u * f).sum(1) < 0.7)
        forward = (np.abs(u[:, 1]) < 0.3) & (np.abs(u[:, 0]) < 0.4)
        mean = lambda a, m: float(a[m].mean()) if m.any() else float("nan")  # noqa: E731
        print(f"{path} {side}: bent forearm of a hanging arm z {mean(f[:, 2], hanging):+.2f} "
              f"x {mean(f[:, 0], hanging):+.2f} ({hanging.sum()} frames); "
              f"upper arm flexed forward z {mean(u[:, 2], forward):+.2f} ({forward.sum()} frames)")


if __name__ == "__main__":
    for p in sys.argv[1:]:
        check(p)
