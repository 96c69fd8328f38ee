#!/usr/bin/env bash
# Makes sure nasm is on PATH: the build assembles libjpeg-turbo's SIMD decoder with it
# (mozjpeg-sys's nasm_simd feature). From Debian's packages when missing (as root).
exec "$(dirname "$0")/setup_debian_tool.sh" nasm nasm ">= 2.13"
