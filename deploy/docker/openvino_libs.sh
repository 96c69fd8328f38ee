#!/usr/bin/env bash
# Copies the part of the OpenVINO install (tools/setup_openvino.sh) that posebridge uses
# on the CPU into DEST: the C API, the core, the CPU plugin, the ONNX frontend, TBB and
# hwloc, about 95 of the wheel's 164 MB (the GPU/NPU plugins, their kernel cache and the
# other frontends stay out). Used by the image's build (deploy/docker/Dockerfile) and by
# deploy/docker/assemble.sh, so the layout verify.sh tests is the image's.
# Usage: deploy/docker/openvino_libs.sh SRC DEST
set -euo pipefail
src="${1:?usage: openvino_libs.sh SRC DEST}"; dest="${2:?usage: openvino_libs.sh SRC DEST}"
mkdir -p "$dest"
for pattern in 'libopenvino_c.so*' 'libopenvino.so*' libopenvino_intel_cpu_plugin.so \
  'libopenvino_onnx_frontend.so*' 'libopenvino_ir_frontend.so*' 'libtbb*.so*' 'libhwloc.so*'; do
  # shellcheck disable=SC2086
  set -- "$src"/$pattern
  [ -e "$1" ] || { echo "openvino_libs: no $pattern in $src (run tools/setup_openvino.sh)" >&2; exit 1; }
  cp -P "$@" "$dest/"
done
