#!/usr/bin/env bash
# Makes sure Debian's chromium is at /usr/bin/chromium for the console's browser test
# (tests/console/). Installed with apt-get when missing; needs root (as in the dev
# container and CI). Without root and without chromium it says so and exits 0, and the
# browser test skips with the same message: nothing else in `make test` needs a browser.
set -euo pipefail
if [ -x /usr/bin/chromium ]; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1 || [ "$(id -u)" -ne 0 ]; then
  echo "setup_chromium: /usr/bin/chromium is missing and cannot be installed here (needs root and apt-get); the console browser test will skip" >&2
  exit 0
fi
echo "setup_chromium: installing chromium from Debian"
export DEBIAN_FRONTEND=noninteractive
apt-get install -y -q --no-install-recommends chromium >/dev/null 2>&1 \
  || { apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends chromium >/dev/null; }
test -x /usr/bin/chromium
