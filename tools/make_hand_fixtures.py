"""MediaPipe Hands (the Python package, 0.10.14, `mp.solutions.hands`) on the hand
fixtures: the reference the Rust hand pipeline is compared against
(tests/http_hands.rs). Static image mode, up to 2 hands, model_complexity 1 (the "full"
models the service runs).

The photos are the three in the npm package fingerpose 0.1.0 (MIT, Andreas Schallwig),
`assets/{fullcurl,halfcurl,nocurl}.jpg`; `--fetch` takes them from the npm registry.

    python tools/make_hand_fixtures.py [--fetch] tests/fixtures/hands
"""

import argparse
import io
import json
import pathlib
import subprocess
import tarfile
import tempfile

import mediapipe as mp
import numpy as np
from PIL import Image

PHOTOS = ["fullcurl.jpg", "halfcurl.jpg", "nocurl.jpg"]


def fetch(out: pathlib.Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(["npm", "pack", "fingerpose@0.1.0", "--pack-destination", tmp], check=True, capture_output=True)
        tgz = next(pathlib.Path(tmp).glob("fingerpose-*.tgz"))
        with tarfile.open(tgz) as t:
            for name in PHOTOS:
                (out / name).write_bytes(t.extractfile(f"package/assets/{name}").read())
            (out / "LICENSE.fingerpose").write_bytes(t.extractfile("package/LICENSE").read())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--fetch", action="store_true")
    args = ap.parse_args()
    out = pathlib.Path(args.dir)
    out.mkdir(parents=True, exist_ok=True)
    if args.fetch:
        fetch(out)
    expected = {"mediapipe": mp.__version__, "images": {}}
    with mp.solutions.hands.Hands(static_image_mode=True, max_num_hands=2, model_complexity=1,
                                  min_detection_confidence=0.5) as hands:
        for name in PHOTOS:
            rgb = np.asarray(Image.open(out / name).convert("RGB"))
            r = hands.process(rgb)
            found = []
            for lm, world, side in zip(r.multi_hand_landmarks or [], r.multi_hand_world_landmarks or [],
                                       r.multi_handedness or []):
                c = side.classification[0]
                found.append({
                    "handedness": c.label,
                    "score": c.score,
                    "landmarks": [[p.x, p.y, p.z] for p in lm.landmark],
                    "world": [[p.x, p.y, p.z] for p in world.landmark],
                })
            expected["images"][name] = {"width": rgb.shape[1], "height": rgb.shape[0], "hands": found}
            print(name, rgb.shape, [h["handedness"] for h in found])
    (out / "expected.json").write_text(json.dumps(expected, indent=1))


if __name__ == "__main__":
    main()
