#!/usr/bin/env bash
# Installs the OpenVINO runtime (C API, CPU plugin, ONNX frontend, TBB) into
# .local/openvino/lib, idempotently, from the PyPI `openvino` wheel, pinned below.
# posebridge loads libopenvino_c.so at run time (src/runtime/openvino/); nothing is linked
# at build time and no binary comes from anywhere but the package registry.
set -euo pipefail
OV_VERSION="${OV_VERSION:-2026.5.0}"
root="$(cd "$(dirname "$0")/.." && pwd)"
dest="$root/.local/openvino/lib"
stamp="$dest/.openvino-$OV_VERSION"
if [ -f "$stamp" ]; then
  exit 0
fi
case "$(uname -m)" in
  x86_64) arch=x86_64 ;;
  aarch64) arch=aarch64 ;;
  *) echo "setup_openvino: unsupported machine $(uname -m)" >&2; exit 1 ;;
esac
python="$(command -v python3 || command -v python || true)"
[ -n "$python" ] || { echo "setup_openvino: python3 with pip is needed to fetch the openvino wheel" >&2; exit 1; }
wheels="$root/.local/wheels"
mkdir -p "$wheels"
pattern="$wheels/openvino-$OV_VERSION-*manylinux*$arch.whl"
# shellcheck disable=SC2086
if ! ls $pattern >/dev/null 2>&1; then
  echo "setup_openvino: fetching openvino==$OV_VERSION wheel from PyPI"
  "$python" -m pip download -q --no-deps --only-binary=:all: \
    --python-version 3.11 --platform "manylinux2014_$arch" --platform "manylinux_2_28_$arch" \
    -d "$wheels" "openvino==$OV_VERSION"
fi
# shellcheck disable=SC2086
wheel="$(ls $pattern | head -n 1)"
rm -rf "$dest.tmp"
mkdir -p "$dest.tmp"
# The wheel's openvino/libs/ holds every shared library the C API needs (the plugins are
# found beside libopenvino.so); the Python bindings are left out.
"$python" - "$wheel" "$dest.tmp" <<'PY'
import os, sys, zipfile
wheel, dest = sys.argv[1:]
with zipfile.ZipFile(wheel) as z:
    for info in z.infolist():
        name = info.filename
        if not name.startswith("openvino/libs/") or name.endswith("/"):
            continue
        out = os.path.join(dest, os.path.basename(name))
        with z.open(info) as src, open(out, "wb") as dst:
            dst.write(src.read())
        os.chmod(out, 0o755)
PY
ls "$dest.tmp"/libopenvino_c.so* >/dev/null
rm -rf "$dest"
mv "$dest.tmp" "$dest"
touch "$stamp"
echo "setup_openvino: installed OpenVINO $OV_VERSION into $dest"
