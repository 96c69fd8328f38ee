#!/usr/bin/env bash
# Assembles the container's runtime filesystem layout in a local folder (docker build
# cannot run on these machines) and, with --run, starts the service from it the way the
# image's ENTRYPOINT does: from that folder, as a non-root user where possible, with the
# tree read-only, finding the library, models and robots on its own.
# Usage: deploy/docker/assemble.sh DIR [--run -- serve-args...]
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
dir="${1:?usage: assemble.sh DIR [--run -- serve args]}"; shift
run=false
if [ "${1:-}" = "--run" ]; then run=true; shift; [ "${1:-}" = "--" ] && shift; fi
"$root/tools/setup_onnxruntime.sh"
"$root/tools/setup_openvino.sh"
# The binary to install: the release build by default (POSEBRIDGE_BIN overrides it).
bin="${POSEBRIDGE_BIN:-$root/target/release/posebridge}"
if [ ! -x "$bin" ]; then
  [ -z "${POSEBRIDGE_BIN:-}" ] || { echo "assemble: $bin is not built" >&2; exit 1; }
  (cd "$root" && cargo build --release --locked --bin posebridge)
fi
[ -e "$dir" ] && chmod -R u+w "$dir"
rm -rf "$dir"
mkdir -p "$dir/opt/posebridge/bin" "$dir/opt/posebridge/lib" "$dir/opt/posebridge/share/posebridge"
cp "$bin" "$dir/opt/posebridge/bin/posebridge"
cp -P "$root/.local/onnxruntime/lib/"libonnxruntime.so* "$dir/opt/posebridge/lib/"
"$root/deploy/docker/openvino_libs.sh" "$root/.local/openvino/lib" "$dir/opt/posebridge/lib"
cp -r "$root/models" "$root/robots" "$dir/opt/posebridge/share/posebridge/"
chmod -R a-w "$dir/opt/posebridge"
echo "assembled $dir/opt/posebridge"
if $run; then
  cd "$dir/opt/posebridge"   # the image's WORKDIR; nothing of the source tree is visible from here
  exec env -u POSEBRIDGE_ORT_LIB -u POSEBRIDGE_OPENVINO_LIB -u POSEBRIDGE_MODELS_DIR POSEBRIDGE_LOG_FORMAT=json \
    ./bin/posebridge serve "$@"
fi
