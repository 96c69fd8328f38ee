#!/usr/bin/env bash
# Installs the ONNX Runtime shared library into .local/onnxruntime/lib, idempotently.
# The library comes from the PyPI onnxruntime wheel whose version matches the `ort`
# crate's API level (ort 2.0.0-rc.15 <-> onnxruntime 1.31.1). No binary is downloaded
# from anywhere but the package registry.
set -euo pipefail
ORT_VERSION="${ORT_VERSION:-1.31.1}"
root="$(cd "$(dirname "$0")/.." && pwd)"
dest="$root/.local/onnxruntime/lib"
lib="$dest/libonnxruntime.so.$ORT_VERSION"
if [ -f "$lib" ]; then
  exit 0
fi
case "$(uname -m)" in
  x86_64) platform=manylinux_2_28_x86_64 ;;
  aarch64) platform=manylinux_2_28_aarch64 ;;
  *) echo "setup_onnxruntime: unsupported machine $(uname -m)" >&2; exit 1 ;;
esac
python="$(command -v python3 || command -v python || true)"
[ -n "$python" ] || { echo "setup_onnxruntime: python3 with pip is needed to fetch the onnxruntime wheel" >&2; exit 1; }
wheels="$root/.local/wheels"
mkdir -p "$wheels" "$dest"
if ! ls "$wheels"/onnxruntime-"$ORT_VERSION"-*"${platform##*_}"*.whl >/dev/null 2>&1; then
  echo "setup_onnxruntime: fetching onnxruntime==$ORT_VERSION wheel from PyPI"
  "$python" -m pip download -q --no-deps --only-binary=:all: \
    --python-version 3.11 --platform "$platform" -d "$wheels" "onnxruntime==$ORT_VERSION"
fi
wheel="$(ls "$wheels"/onnxruntime-"$ORT_VERSION"-*"${platform##*_}"*.whl | head -n 1)"
"$python" - "$wheel" "$dest" "$ORT_VERSION" <<'PY'
import sys, zipfile, os
wheel, dest, version = sys.argv[1:]
name = f"onnxruntime/capi/libonnxruntime.so.{version}"
with zipfile.ZipFile(wheel) as z:
    data = z.read(name)
tmp = os.path.join(dest, f".libonnxruntime.so.{version}.tmp")
with open(tmp, "wb") as f:
    f.write(data)
os.replace(tmp, os.path.join(dest, f"libonnxruntime.so.{version}"))
PY
ln -sfn "libonnxruntime.so.$ORT_VERSION" "$dest/libonnxruntime.so"
echo "setup_onnxruntime: installed $lib"
