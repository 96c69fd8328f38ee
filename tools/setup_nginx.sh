#!/usr/bin/env bash
# Makes sure nginx is installed: the cross-replica test (tests/it/replicas.rs) runs two
# replicas behind a real nginx, the router deploy/k8s/router configures. Installed from
# Debian's packages with apt-get when missing; needs root (as in the dev container and
# CI) or an existing nginx. Only the binary is used: the test runs it with its own prefix,
# config and logs in a temp dir, so the package's service is never started here
# (RUNLEVEL=1 keeps invoke-rc.d from starting it on install).
set -euo pipefail
if command -v nginx >/dev/null 2>&1 || [ -x /usr/sbin/nginx ]; then
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "setup_nginx: nginx is missing and apt-get is not available; install nginx (>= 1.13.10, for grpc_pass)" >&2
  exit 1
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "setup_nginx: nginx is missing; run as root or: apt-get install nginx" >&2
  exit 1
fi
echo "setup_nginx: installing nginx from Debian"
export DEBIAN_FRONTEND=noninteractive RUNLEVEL=1
apt-get install -y -q --no-install-recommends nginx >/dev/null 2>&1 \
  || { apt-get update -q >/dev/null && apt-get install -y -q --no-install-recommends nginx >/dev/null; }
[ -x /usr/sbin/nginx ] || command -v nginx >/dev/null
