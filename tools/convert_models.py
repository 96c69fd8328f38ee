#!/usr/bin/env python3
"""Convert MediaPipe's TFLite models (from the mediapipe==0.10.14 wheel) to ONNX.

For each model this script:
  1. extracts the .tflite file from the wheel (downloaded by pip, by name and version);
  2. materialises sparse (DENSIFY) weights as dense constants, because tf2onnx cannot
     convert DENSIFY: the dense values are read from a TFLite interpreter that preserves
     all tensors, written into the flatbuffer as plain buffers, and the DENSIFY ops removed;
  3. converts the flatbuffer with tf2onnx;
  4. makes the leading batch dimension dynamic (graph inputs/outputs become `batch`, and
     Reshape targets with a literal leading 1 copy the input's batch dimension instead);
  5. checks the ONNX model against the TFLite interpreter on random inputs (max abs
     difference per output) and checks that a batch of 3 equals 3 single runs;
  6. writes models/<name>.onnx and models/manifest.json (source, checksums, tensors,
     normalisation, licence).

Usage: tools/.venv-convert/bin/python tools/convert_models.py [--out models]
(`make models` creates that venv from tools/requirements-convert.txt and runs this.)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import numpy as np  # noqa: E402
import onnx  # noqa: E402
import onnxruntime as ort  # noqa: E402
import tensorflow as tf  # noqa: E402
import tf2onnx  # noqa: E402
from onnx import numpy_helper  # noqa: E402
from tensorflow.lite.python import schema_py_generated as schema  # noqa: E402
from tensorflow.lite.tools import flatbuffer_utils  # noqa: E402

WHEEL = ("mediapipe", "0.10.14")
OPSET = 17

# Output roles follow the tensor order MediaPipe's graphs split the model outputs by
# (tensors_to_pose_landmarks_and_segmentation.pbtxt, hand_landmark_cpu.pbtxt, ...).
MODELS = {
    "pose_detection": {
        "path": "mediapipe/modules/pose_detection/pose_detection.tflite",
        "normalisation": {"range": [-1.0, 1.0], "layout": "NHWC", "channels": "RGB"},
        "roles": ["boxes", "scores"],
    },
    "pose_landmark_full": {
        "path": "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
        "normalisation": {"range": [0.0, 1.0], "layout": "NHWC", "channels": "RGB"},
        "roles": ["landmarks", "pose_flag", "segmentation", "heatmap", "world_landmarks"],
    },
    "palm_detection_full": {
        "path": "mediapipe/modules/palm_detection/palm_detection_full.tflite",
        "normalisation": {"range": [0.0, 1.0], "layout": "NHWC", "channels": "RGB"},
        "roles": ["boxes", "scores"],
    },
    "hand_landmark_full": {
        "path": "mediapipe/modules/hand_landmark/hand_landmark_full.tflite",
        "normalisation": {"range": [0.0, 1.0], "layout": "NHWC", "channels": "RGB"},
        "roles": ["landmarks", "hand_flag", "handedness", "world_landmarks"],
    },
}


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def fetch_wheel(cache: Path) -> Path:
    """Returns the mediapipe wheel, downloading it by name and version if needed."""
    cache.mkdir(parents=True, exist_ok=True)
    pattern = f"{WHEEL[0]}-{WHEEL[1]}-*.whl"
    found = sorted(cache.glob(pattern))
    if not found:
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "--no-deps", "-q", "-d", str(cache),
             f"{WHEEL[0]}=={WHEEL[1]}"],
            check=True,
        )
        found = sorted(cache.glob(pattern))
    if not found:
        raise SystemExit(f"pip download did not produce {pattern} in {cache}")
    return found[0]


def builtin_code(model, op) -> int:
    code = model.operatorCodes[op.opcodeIndex]
    # Old flatbuffers keep small codes in deprecatedBuiltinCode; the larger of the two wins.
    return max(code.builtinCode, code.deprecatedBuiltinCode)


def densify(tflite: bytes) -> tuple[bytes, int]:
    """Replaces every DENSIFY op by a dense constant holding its output."""
    model = flatbuffer_utils.convert_bytearray_to_object(bytearray(tflite))
    graph = model.subgraphs[0]
    densify_ops = [op for op in graph.operators
                   if builtin_code(model, op) == schema.BuiltinOperator.DENSIFY]
    if not densify_ops:
        return tflite, 0
    # Without default delegates: XNNPACK would swallow the DENSIFY ops and their outputs
    # would never be materialised, so the preserved tensors would hold garbage.
    interpreter = tf.lite.Interpreter(
        model_content=bytes(tflite),
        experimental_preserve_all_tensors=True,
        experimental_op_resolver_type=tf.lite.experimental.OpResolverType.BUILTIN_WITHOUT_DEFAULT_DELEGATES,
    )
    interpreter.allocate_tensors()
    for detail in interpreter.get_input_details():
        interpreter.set_tensor(detail["index"], np.zeros(detail["shape"], detail["dtype"]))
    interpreter.invoke()
    for op in densify_ops:
        out = op.outputs[0]
        dense = np.ascontiguousarray(interpreter.get_tensor(out))
        buffer = schema.BufferT()
        buffer.data = np.frombuffer(dense.tobytes(), dtype=np.uint8)
        model.buffers.append(buffer)
        graph.tensors[out].buffer = len(model.buffers) - 1
        # The sparse source is orphaned now, but converters still parse every constant:
        # give it the dense data so nothing sparse is left in the file.
        source = graph.tensors[op.inputs[0]]
        source.buffer = graph.tensors[out].buffer
        source.shape = graph.tensors[out].shape
        source.type = graph.tensors[out].type
        source.sparsity = None
    graph.operators = [op for op in graph.operators if op not in densify_ops]
    return bytes(flatbuffer_utils.convert_object_to_bytearray(model)), len(densify_ops)


def make_batch_dynamic(model: onnx.ModelProto) -> int:
    """Turns the leading dimension of inputs/outputs into `batch`; returns reshapes patched."""
    graph = model.graph
    for value in list(graph.input) + list(graph.output):
        dim = value.type.tensor_type.shape.dim[0]
        dim.ClearField("dim_value")
        dim.dim_param = "batch"
    initializers = {init.name: init for init in graph.initializer}
    patched = 0
    for node in graph.node:
        if node.op_type != "Reshape" or node.input[1] not in initializers:
            continue
        init = initializers[node.input[1]]
        shape = numpy_helper.to_array(init).copy()
        if shape.size and shape[0] == 1:
            # 0 copies the input's leading (batch) dimension; -1 could clash with another -1.
            shape[0] = 0
            init.CopyFrom(numpy_helper.from_array(shape.astype(np.int64), init.name))
            patched += 1
    # Stale intermediate shapes would pin the batch back to 1.
    del graph.value_info[:]
    return patched


def random_input(shape, rng, lo, hi) -> np.ndarray:
    return rng.uniform(lo, hi, size=shape).astype(np.float32)


def verify(tflite: bytes, onnx_path: Path, lo: float, hi: float, rng) -> dict:
    """Max abs difference per output between TFLite and ONNX, and batch-of-3 consistency."""
    interpreter = tf.lite.Interpreter(model_content=tflite)
    interpreter.allocate_tensors()
    inp = interpreter.get_input_details()[0]
    outs = interpreter.get_output_details()
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    session = ort.InferenceSession(str(onnx_path), options, providers=["CPUExecutionProvider"])
    onnx_in = session.get_inputs()[0].name
    onnx_outs = [o.name for o in session.get_outputs()]
    max_diff = [0.0] * len(outs)
    max_mag = [0.0] * len(outs)
    singles = []
    for _ in range(3):
        x = random_input(inp["shape"], rng, lo, hi)
        interpreter.set_tensor(inp["index"], x)
        interpreter.invoke()
        got = session.run(onnx_outs, {onnx_in: x})
        singles.append((x, got))
        for i, detail in enumerate(outs):
            want = interpreter.get_tensor(detail["index"])
            max_diff[i] = max(max_diff[i], float(np.max(np.abs(want - got[i]))))
            max_mag[i] = max(max_mag[i], float(np.max(np.abs(want))))
    batch = np.concatenate([x for x, _ in singles], axis=0)
    batched = session.run(onnx_outs, {onnx_in: batch})
    batch_diff = 0.0
    for b, (_, single) in enumerate(singles):
        for i in range(len(outs)):
            batch_diff = max(batch_diff, float(np.max(np.abs(batched[i][b] - single[i][0]))))
    return {
        "max_abs_diff_vs_tflite": dict(zip(onnx_outs, max_diff)),
        "max_abs_tflite_output": dict(zip(onnx_outs, max_mag)),
        "max_abs_diff_batch3_vs_single": batch_diff,
    }


def convert(name: str, spec: dict, wheel: zipfile.ZipFile, wheel_sha: str, out_dir: Path, rng):
    tflite = wheel.read(spec["path"])
    dense, densified = densify(tflite)
    with tempfile.TemporaryDirectory() as tmp:
        tmp_tflite = Path(tmp) / f"{name}.tflite"
        tmp_tflite.write_bytes(dense)
        model, _ = tf2onnx.convert.from_tflite(str(tmp_tflite), opset=OPSET)
    patched = make_batch_dynamic(model)
    model.producer_name = "posebridge tools/convert_models.py"
    onnx.checker.check_model(model)
    out_path = out_dir / f"{name}.onnx"
    onnx_bytes = model.SerializeToString()
    out_path.write_bytes(onnx_bytes)

    lo, hi = spec["normalisation"]["range"]
    check = verify(dense, out_path, lo, hi, rng)
    # The densified flatbuffer must compute what the original computes.
    check_orig = verify_tflite_equal(tflite, dense, lo, hi, rng)

    inputs = [{"name": i.name, "shape": dims(i)} for i in model.graph.input]
    outputs = [{"name": o.name, "shape": dims(o), "role": role}
               for o, role in zip(model.graph.output, spec["roles"])]
    entry = {
        "file": out_path.name,
        "sha256": sha256(onnx_bytes),
        "bytes": len(onnx_bytes),
        "source": {
            "wheel": f"{WHEEL[0]}=={WHEEL[1]}",
            "wheel_sha256": wheel_sha,
            "path": spec["path"],
            "sha256": sha256(tflite),
        },
        "conversion": {
            "tool": f"tf2onnx {tf2onnx.__version__}, tensorflow {tf.__version__}",
            "opset": OPSET,
            "densified_ops": densified,
            "reshapes_made_batch_dynamic": patched,
            **check,
            "densified_vs_original_tflite_max_abs_diff": check_orig,
        },
        "inputs": inputs,
        "outputs": outputs,
        "normalisation": spec["normalisation"],
        "licence": "Apache-2.0",
    }
    print(f"{name}: {len(onnx_bytes)} bytes, densified {densified} ops, "
          f"{patched} reshapes batch-dynamic")
    for out_name, diff in check["max_abs_diff_vs_tflite"].items():
        mag = check["max_abs_tflite_output"][out_name]
        print(f"  {out_name:<12} max |onnx - tflite| = {diff:.3e}  (max |tflite| = {mag:.3e})")
    print(f"  batch of 3 vs single runs: max abs diff {check['max_abs_diff_batch3_vs_single']:.3e}")
    print(f"  densified vs original tflite: max abs diff {check_orig:.3e}")
    return entry


def verify_tflite_equal(original: bytes, dense: bytes, lo, hi, rng) -> float:
    a = tf.lite.Interpreter(model_content=original)
    b = tf.lite.Interpreter(model_content=dense)
    a.allocate_tensors()
    b.allocate_tensors()
    inp = a.get_input_details()[0]
    x = random_input(inp["shape"], rng, lo, hi)
    a.set_tensor(inp["index"], x)
    b.set_tensor(b.get_input_details()[0]["index"], x)
    a.invoke()
    b.invoke()
    diff = 0.0
    for da, db in zip(a.get_output_details(), b.get_output_details()):
        diff = max(diff, float(np.max(np.abs(a.get_tensor(da["index"]) - b.get_tensor(db["index"])))))
    return diff


def dims(value) -> list:
    return [d.dim_param if d.dim_param else d.dim_value for d in value.type.tensor_type.shape.dim]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    root = Path(__file__).resolve().parent.parent
    parser.add_argument("--out", type=Path, default=root / "models")
    parser.add_argument("--cache", type=Path, default=root / ".local" / "wheels")
    parser.add_argument("--only", nargs="*", help="convert only these models")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    wheel_path = fetch_wheel(args.cache)
    wheel_sha = sha256(wheel_path.read_bytes())
    rng = np.random.default_rng(20261212)
    manifest_path = args.out / "manifest.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    manifest.setdefault("models", {})
    with zipfile.ZipFile(wheel_path) as wheel:
        for name, spec in MODELS.items():
            if args.only and name not in args.only:
                continue
            manifest["models"][name] = convert(name, spec, wheel, wheel_sha, args.out, rng)
    manifest["licence"] = {
        "spdx": "Apache-2.0",
        "text": "LICENSE-MODELS (Apache License 2.0), NOTICE",
        "copyright": "Copyright The MediaPipe Authors (Google LLC)",
    }
    manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    print(f"wrote {manifest_path}")


if __name__ == "__main__":
    main()
