#!/usr/bin/env python3
"""Time MediaPipe 0.10.14's own Python package on the frames `posebridge bench` uses.

Modes (model_complexity=1, as the parity fixtures):
  static    static_image_mode=True: detector + landmarks on every frame;
  tracking  static_image_mode=False: each frame repeated, so the ROI is tracked and the
            detector runs once per frame's run;
  sequence  static_image_mode=False over a folder of stream frames in order (looped), as
            a teleop stream sends them (`teleop_client --save-frames`);
each in 1 process, or in N processes at once (timed together behind a barrier: the peer a
2-core server competes with).

Frames where MediaPipe finds nobody are skipped, as `posebridge bench` skips them.
Usage: tools/.venv-reference/bin/python tools/bench_mediapipe.py tests/fixtures/pose [--seconds 5]
       ... --mode tracking --processes 2 --json   (one measurement, as JSON)
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp_proc
import os
import time
from pathlib import Path

os.environ.setdefault("GLOG_minloglevel", "2")

import numpy as np  # noqa: E402
from PIL import Image  # noqa: E402

MODES = ("static", "tracking", "sequence")


def read_frames(folder: Path) -> list[np.ndarray]:
    return [
        np.asarray(Image.open(p).convert("RGB"))
        for p in sorted(folder.iterdir())
        if p.suffix.lower() in (".png", ".jpg", ".jpeg")
    ]


def load_frames(folder: Path) -> list[np.ndarray]:
    """The folder's frames in which MediaPipe finds a person."""
    import mediapipe as mp

    frames = []
    for img in read_frames(folder):
        with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
            if pose.process(img).pose_landmarks is not None:
                frames.append(img)
    return frames


def rate(mode: str, folder: str, seconds: float, out=None, barrier=None) -> float:
    """Frames per second of one process in `mode`."""
    import mediapipe as mp

    # A stream's frames are all sent, person or not, as the teleop client sends them.
    frames = read_frames(Path(folder)) if mode == "sequence" else load_frames(Path(folder))
    static = mode == "static"
    with mp.solutions.pose.Pose(static_image_mode=static, model_complexity=1, smooth_landmarks=True) as pose:
        for f in frames:  # warm-up (and, tracking, the first detection)
            pose.process(f)
        if barrier is not None:
            barrier.wait()  # every process times the same window
        n, start, cpu = 0, time.perf_counter(), time.process_time()
        while time.perf_counter() - start < seconds:
            if mode == "tracking":
                # Each frame repeated for an equal share of the window: tracked after the first.
                f = frames[min(int((time.perf_counter() - start) / seconds * len(frames)), len(frames) - 1)]
            else:
                f = frames[n % len(frames)]
            pose.process(f)
            n += 1
        # Frames per second, and CPU seconds (every thread of the process) per frame: on a
        # shared machine the second does not depend on the share of the cores it got.
        result = (n / (time.perf_counter() - start), (time.process_time() - cpu) / n)
    if out is not None:
        out.put(result)
    return result


def measure(mode: str, folder: str, seconds: float, processes: int) -> tuple[float, float]:
    """Total frames per second of `processes` processes in `mode`, timed together, and their
    mean CPU seconds per frame."""
    if processes == 1:
        return rate(mode, folder, seconds)
    # Fresh interpreters: forking after MediaPipe has started its threads deadlocks.
    ctx = mp_proc.get_context("spawn")
    queue, barrier = ctx.Queue(), ctx.Barrier(processes)
    procs = [ctx.Process(target=rate, args=(mode, folder, seconds, queue, barrier)) for _ in range(processes)]
    for p in procs:
        p.start()
    rows = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return sum(r[0] for r in rows), sum(r[1] for r in rows) / len(rows)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("frames", type=Path)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--mode", choices=MODES, help="one measurement (default: the table)")
    parser.add_argument("--processes", type=int, default=1)
    parser.add_argument("--json", action="store_true", help="print the measurement as JSON")
    args = parser.parse_args()
    if args.mode:
        fps, cpu = measure(args.mode, str(args.frames), args.seconds, args.processes)
        row = {"mode": args.mode, "processes": args.processes, "fps": fps,
               "ms_per_frame": 1e3 * args.processes / fps, "cpu_ms_per_frame": 1e3 * cpu}
        print(json.dumps(row) if args.json else row)
        return
    frames = load_frames(args.frames)
    print(f"frames: {len(frames)} with a person, from {args.frames}")
    static = measure("static", str(args.frames), args.seconds, 1)[0]
    tracking = measure("tracking", str(args.frames), args.seconds, 1)[0]
    two = measure("static", str(args.frames), args.seconds, 2)[0]
    print("| MediaPipe 0.10.14 (Python) | ms/frame | frames/s |")
    print("|---|---|---|")
    print(f"| static mode, 1 process | {1e3 / static:.2f} | {static:.1f} |")
    print(f"| tracking mode, 1 process | {1e3 / tracking:.2f} | {tracking:.1f} |")
    print(f"| static mode, 2 processes | – | {two:.1f} |")


if __name__ == "__main__":
    main()
