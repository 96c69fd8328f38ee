#!/usr/bin/env bash
# Makes sure nasm is on PATH: the build assembles libjpeg-turbo's SIMD decoder with it
# (mozjpeg-sys's nasm_simd feature). Installed from Debian's packages with apt-get when
# missing; needs root (as in the dev container) or an existing nasm.
set -euo pipefail
if command -v nasm >/dev/null 2>&1; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "setup_nasm: nasm is missing and apt-get is not available; install nasm (>= 2.13)" >&2
  exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "setup_nasm: nasm is missing; run as root or: apt-get install nasm" >&2
  exit 1
fi
echo "setup_nasm: installing nasm from Debian"
apt-get install -y -q nasm >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q nasm >/dev/null; }
command -v nasm >/dev/null
