#!/usr/bin/env python3
"""Write the pose parity fixtures: images and MediaPipe 0.10.14's own keypoints for them.

Images come from scikit-image's `astronaut.png` (NASA, public domain) and variants derived
from it that exercise rotation, mirroring, letterboxing and a small off-centre person, plus
a frame with nobody in it. Each is run through `mp.solutions.pose` with
`static_image_mode=True, model_complexity=1` (the Python API's defaults otherwise) and
the results written to tests/fixtures/pose/expected.json.

Usage: tools/.venv-reference/bin/python tools/make_pose_fixtures.py
(`make fixtures` creates that venv from tools/requirements-reference.txt and runs this.)
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import mediapipe as mp
import numpy as np
from PIL import Image
from skimage import data

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "fixtures" / "pose"
NAMES = [lm.name.lower() for lm in mp.solutions.pose.PoseLandmark]


def canvas(w: int, h: int, value: int = 96) -> np.ndarray:
    return np.full((h, w, 3), value, dtype=np.uint8)


def paste(dst: np.ndarray, src: np.ndarray, x: int, y: int) -> np.ndarray:
    out = dst.copy()
    out[y:y + src.shape[0], x:x + src.shape[1]] = src
    return out


def gradient(w: int, h: int) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(0, 255, w), np.linspace(0, 255, h))
    return np.dstack([xs, ys, np.full((h, w), 60.0)]).astype(np.uint8)


def variants() -> dict[str, np.ndarray]:
    astronaut = data.astronaut()  # 512×512 RGB
    small = np.asarray(Image.fromarray(astronaut).resize((224, 224), Image.BILINEAR))
    rotated = np.asarray(Image.fromarray(astronaut).rotate(30, resample=Image.BILINEAR, expand=True, fillcolor=(96, 96, 96)))
    return {
        "astronaut": astronaut,
        "astronaut_mirrored": astronaut[:, ::-1].copy(),
        "astronaut_rot90": np.rot90(astronaut).copy(),
        "astronaut_rot30": rotated,
        "astronaut_wide": paste(canvas(960, 512), astronaut, 224, 0),
        "astronaut_tall": paste(canvas(512, 900), astronaut, 0, 300),
        "astronaut_small_offcentre": paste(canvas(640, 480), small, 380, 60),
        "empty_gradient": gradient(320, 240),
    }


def run(pose, image: np.ndarray) -> dict:
    h, w = image.shape[:2]
    result = pose.process(image)
    people = []
    if result.pose_landmarks is not None:
        people.append({
            "keypoints": [
                {"name": n, "x": lm.x * w, "y": lm.y * h, "z": lm.z * w, "visibility": lm.visibility}
                for n, lm in zip(NAMES, result.pose_landmarks.landmark)
            ],
            "world_keypoints": [
                {"name": n, "x": lm.x, "y": lm.y, "z": lm.z}
                for n, lm in zip(NAMES, result.pose_world_landmarks.landmark)
            ],
        })
    return {"width": w, "height": h, "people": people}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    expected = {
        "reference": f"mediapipe {mp.__version__} mp.solutions.pose(static_image_mode=True, model_complexity=1)",
        "source": "scikit-image data.astronaut() (NASA, public domain) and variants derived from it",
        "fixtures": {},
    }
    for name, image in variants().items():
        # Fresh graph per image: static mode keeps no state, this makes it explicit.
        with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
            png = OUT / f"{name}.png"
            Image.fromarray(image).save(png, optimize=True)
            # Read back what was written, so the reference sees exactly the fixture's pixels.
            pixels = np.asarray(Image.open(png).convert("RGB"))
            expected["fixtures"][png.name] = run(pose, pixels)
        with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
            if name == "astronaut":
                # One JPEG, decoded here by Pillow (libjpeg-turbo): decoders may differ by a
                # grey level or two, which the parity bounds must tolerate.
                jpg = OUT / f"{name}.jpg"
                Image.fromarray(image).save(jpg, quality=92)
                pixels = np.asarray(Image.open(io.BytesIO(jpg.read_bytes())).convert("RGB"))
                expected["fixtures"][jpg.name] = run(pose, pixels)
    path = OUT / "expected.json"
    path.write_text(json.dumps(expected, indent=1) + "\n")
    for name, fx in expected["fixtures"].items():
        print(f"{name:32} {fx['width']}x{fx['height']} people={len(fx['people'])}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
