#!/usr/bin/env bash
# Makes sure COMMAND is installed, from Debian's package PACKAGE with apt-get when missing;
# needs root (as in the dev container, the image build and CI) or an existing COMMAND.
# Services a package ships are not started (RUNLEVEL=1 keeps invoke-rc.d from it): only
# the binary is wanted. Usage: tools/setup_debian_tool.sh COMMAND PACKAGE MINIMUM
# (MINIMUM names the version needed, for the message when it cannot be installed).
set -euo pipefail
cmd=$1 package=$2 minimum=$3
have() { command -v "$cmd" >/dev/null 2>&1 || [ -x "/usr/sbin/$cmd" ]; }
if have; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "setup: $cmd is missing and apt-get is not available; install $package ($minimum)" >&2
  exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "setup: $cmd is missing; run as root or: apt-get install $package" >&2
  exit 1
fi
echo "setup: installing $package from Debian"
export DEBIAN_FRONTEND=noninteractive RUNLEVEL=1
apt-get install -y -q --no-install-recommends "$package" >/dev/null 2>&1 \
  || { apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends "$package" >/dev/null; }
have
