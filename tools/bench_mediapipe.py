#!/usr/bin/env python3
"""Time MediaPipe 0.10.14's own Python package on the frames `posebridge bench` uses.

Modes (model_complexity=1, as the parity fixtures):
  static    static_image_mode=True: detector + landmarks on every frame, one process;
  tracking  static_image_mode=False: the same frame repeated, so the ROI is tracked and
            the detector runs once;
  2 procs   static mode in two processes at once (the peer a 2-core server competes with).

Frames where MediaPipe finds nobody are skipped, as `posebridge bench` skips them.
Usage: tools/.venv-reference/bin/python tools/bench_mediapipe.py tests/fixtures/pose [--seconds 5]
"""

from __future__ import annotations

import argparse
import multiprocessing as mp_proc
import os
import time
from pathlib import Path

os.environ.setdefault("GLOG_minloglevel", "2")

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402


def load_frames(folder: Path) -> list[np.ndarray]:
    import mediapipe as mp

    frames = []
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            continue
        img = np.asarray(Image.open(path).convert("RGB"))
        with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
            if pose.process(img).pose_landmarks is not None:
                frames.append(img)
    return frames


def static_rate(folder: str, seconds: float, out=None, barrier=None) -> float:
    import mediapipe as mp

    frames = load_frames(Path(folder))
    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
        for f in frames:  # warm-up
            pose.process(f)
        if barrier is not None:
            barrier.wait()  # both processes time the same window
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            pose.process(frames[n % len(frames)])
            n += 1
        rate = n / (time.perf_counter() - start)
    if out is not None:
        out.put(rate)
    return rate


def tracking_rate(folder: str, seconds: float) -> float:
    import mediapipe as mp

    frames = load_frames(Path(folder))
    total, elapsed = 0, 0.0
    for f in frames:
        with mp.solutions.pose.Pose(static_image_mode=False, model_complexity=1, smooth_landmarks=True) as pose:
            pose.process(f)  # detection; the following frames are tracked
            n, start = 0, time.perf_counter()
            while time.perf_counter() - start < seconds / len(frames):
                pose.process(f)
                n += 1
            total += n
            elapsed += time.perf_counter() - start
    return total / elapsed


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("frames", type=Path)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    frames = load_frames(args.frames)
    print(f"frames: {len(frames)} with a person, from {args.frames}")
    static = static_rate(str(args.frames), args.seconds)
    tracking = tracking_rate(str(args.frames), args.seconds)
    # Fresh interpreters: forking after MediaPipe has started its threads deadlocks.
    ctx = mp_proc.get_context("spawn")
    queue, barrier = ctx.Queue(), ctx.Barrier(2)
    procs = [ctx.Process(target=static_rate, args=(str(args.frames), args.seconds, queue, barrier)) for _ in range(2)]
    for p in procs:
        p.start()
    two = sum(queue.get() for _ in procs)
    for p in procs:
        p.join()
    print("| MediaPipe 0.10.14 (Python) | ms/frame | frames/s |")
    print("|---|---|---|")
    print(f"| static mode, 1 process | {1e3 / static:.2f} | {static:.1f} |")
    print(f"| tracking mode, 1 process | {1e3 / tracking:.2f} | {tracking:.1f} |")
    print(f"| static mode, 2 processes | – | {two:.1f} |")


if __name__ == "__main__":
    main()
