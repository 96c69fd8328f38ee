#!/usr/bin/env bash
# Verifies deploy/ for real, here and in CI (issue 8):
#  1. assembles the container's runtime layout (deploy/docker/assemble.sh) and starts the
#     service from it, read-only and as an unprivileged user, proving the entrypoint,
#     paths and library discovery;
#  2. `promtool check metrics` on its /metrics, `check config` and `check rules` on deploy/;
#  3. a real Prometheus (Debian's package) scrapes it until `up == 1`;
#  4. every metric the dashboard and the alert rules name exists in /metrics;
#  5. the Kubernetes manifests validate against the API schemas (kubernetes-validate) and
#     the ConfigMap's config passes `posebridge check-config`;
#  6. the image ships both runtimes: the other backend serves from the layout too;
#  7. SIGTERM stops it cleanly.
# Needs promtool/prometheus (unpacked from Debian's package into .local/ when missing) and
# the venv tools/.venv-deploy (make deploy-venv).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"
work="$root/target/deploy-verify"
[ -e "$work" ] && chmod -R u+w "$work"
rm -rf "$work"; mkdir -p "$work"
say() { printf '[verify] %s\n' "$*"; }
fail() { printf '[verify] FAILED: %s\n' "$*" >&2; exit 1; }

# Prometheus and promtool from Debian's package, unpacked into .local/ (no root needed:
# `apt-get download` + `dpkg-deb -x`); the package lists are refreshed first only as root.
prom_dir="$root/.local/prometheus"
if ! command -v promtool >/dev/null || ! command -v prometheus >/dev/null; then
  if [ ! -x "$prom_dir/usr/bin/promtool" ]; then
    say "fetching prometheus from Debian's packages into .local/prometheus"
    debs="$root/.local/debs"; mkdir -p "$debs"
    (cd "$debs" && apt-get download prometheus >/dev/null 2>&1) \
      || { [ "$(id -u)" = 0 ] && apt-get update -q >/dev/null && (cd "$debs" && apt-get download prometheus >/dev/null 2>&1); } \
      || fail "could not download Debian's prometheus package (apt-get download prometheus)"
    dpkg-deb -x "$(ls "$debs"/prometheus_*.deb | head -n 1)" "$prom_dir"
  fi
  export PATH="$prom_dir/usr/bin:$PATH"
fi
py="$root/tools/.venv-deploy/bin/python"
[ -x "$py" ] || fail "tools/.venv-deploy missing: make deploy-venv"

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
http=$(free_port); grpc=$(free_port); teleop=$(free_port); prom=$(free_port)

# Any build of the binary proves the layout; `make test` has the debug one at hand.
bin="${POSEBRIDGE_BIN:-$root/target/debug/posebridge}"
[ -x "$bin" ] || cargo build --locked --bin posebridge
# As the image: an unprivileged user, from the install tree (read-only), no source tree.
as_user=()
if [ "$(id -u)" = 0 ] && id nobody >/dev/null 2>&1; then as_user=(setpriv --reuid=nobody --regid=nogroup --clear-groups); fi
# The layout goes where that user can reach it: the clone may sit under a 0700 directory
# (a root home, mktemp -d), so not under target/ but in a fresh world-traversable
# directory of its own, removed on exit.
rootfs="$work/rootfs"
if [ ${#as_user[@]} -gt 0 ]; then
  layout=$(mktemp -d "${TMPDIR:-/tmp}/posebridge-verify.XXXXXX")
  "${as_user[@]}" test -x "$layout/.." 2>/dev/null || { rmdir "$layout"; layout=$(mktemp -d /tmp/posebridge-verify.XXXXXX); }
  chmod 755 "$layout"
  rootfs="$layout/rootfs"
fi
say "assembling the runtime layout ($bin) in $rootfs"
POSEBRIDGE_BIN="$bin" deploy/docker/assemble.sh "$rootfs" >/dev/null
# The image's ENTRYPOINT and WORKDIR, with nothing of the source tree in reach:
# `serve ARGS...` from the layout, logging to LOG; the pid is left in $started.
start_layout() { # LOG ARGS...
  local log=$1; shift
  (cd "$rootfs/opt/posebridge" && exec env -i PATH=/usr/bin:/bin POSEBRIDGE_LOG_FORMAT=json \
    "${as_user[@]}" ./bin/posebridge serve "$@") > "$log" 2>&1 &
  started=$!
}
# Waits for /readyz on PORT, then checks that the library the service logged is the layout's.
ready_from_layout() { # PID LOG PORT
  for _ in $(seq 1 600); do
    curl -sf "127.0.0.1:$3/readyz" >/dev/null && break
    kill -0 "$1" 2>/dev/null || { cat "$2"; fail "the service exited"; }
    sleep 0.1
  done
  curl -sf "127.0.0.1:$3/readyz" >/dev/null || { cat "$2"; fail "not ready"; }
  local lib
  lib=$(realpath "$(grep -o '"library":"[^"]*"' "$2" | head -1 | cut -d'"' -f4)")
  case "$lib" in "$(realpath "$rootfs")/opt/posebridge/lib/"*) say "library found in the layout: $lib" ;;
    *) fail "library loaded from $lib, not the assembled layout" ;; esac
}
start_layout "$work/service.log" \
  --http-addr "127.0.0.1:$http" --grpc-addr "127.0.0.1:$grpc" --teleop-addr "127.0.0.1:$teleop"
pid=$started
cleanup() {
  kill -TERM "$pid" 2>/dev/null || true; [ -n "${ppid_:-}" ] && kill "$ppid_" 2>/dev/null || true
  [ -n "${pid2:-}" ] && kill -TERM "$pid2" 2>/dev/null || true
  [ -n "${layout:-}" ] && { wait "$pid" 2>/dev/null || true; [ -n "${pid2:-}" ] && { wait "$pid2" 2>/dev/null || true; }; chmod -R u+w "$layout"; rm -rf "$layout"; }
  return 0
}
trap cleanup EXIT
ready_from_layout "$pid" "$work/service.log" "$http"
models=$(curl -sf "127.0.0.1:$http/v1/models" | "$py" -c 'import json,sys; print(json.load(sys.stdin)["models"][0]["path"])')
case "$models" in *"/share/posebridge/models/"*) say "models found in the layout: $models" ;;
  *) fail "models loaded from $models" ;; esac
"$bin" probe --url "http://127.0.0.1:$http/readyz" || fail "probe (the HEALTHCHECK) failed"

say "promtool"
curl -sf "127.0.0.1:$http/metrics" > "$work/metrics.txt"
promtool check metrics < "$work/metrics.txt" || fail "promtool check metrics"
promtool check config deploy/prometheus/prometheus.yml >/dev/null || fail "promtool check config"
promtool check rules deploy/prometheus/alerts.yml >/dev/null || fail "promtool check rules"

say "prometheus scrapes the service"
cat > "$work/prometheus.yml" <<YAML
global: {scrape_interval: 1s, evaluation_interval: 1s}
rule_files: ["$root/deploy/prometheus/alerts.yml"]
scrape_configs:
  - job_name: posebridge
    static_configs: [{targets: ["127.0.0.1:$http"]}]
YAML
prometheus --config.file="$work/prometheus.yml" --storage.tsdb.path="$work/tsdb" \
  --web.listen-address="127.0.0.1:$prom" > "$work/prometheus.log" 2>&1 &
ppid_=$!
up=""
for _ in $(seq 1 60); do
  up=$(curl -sf "127.0.0.1:$prom/api/v1/query" --data-urlencode 'query=up{job="posebridge"}' \
    | "$py" -c 'import json,sys; r=json.load(sys.stdin)["data"]["result"]; print(r[0]["value"][1] if r else "")' 2>/dev/null || true)
  [ "$up" = 1 ] && break
  sleep 0.5
done
[ "$up" = 1 ] || { tail -20 "$work/prometheus.log"; fail "prometheus never saw up == 1"; }
ready=$(curl -sf "127.0.0.1:$prom/api/v1/query" --data-urlencode 'query=posebridge_ready' \
  | "$py" -c 'import json,sys; print(json.load(sys.stdin)["data"]["result"][0]["value"][1])')
[ "$ready" = 1 ] || fail "posebridge_ready scraped as $ready"
rules=$(curl -sf "127.0.0.1:$prom/api/v1/rules" | "$py" -c 'import json,sys; print(sum(len(g["rules"]) for g in json.load(sys.stdin)["data"]["groups"]))')
say "prometheus: up == 1, posebridge_ready == 1, $rules alert rules loaded"

say "dashboard and alerts name only metrics that exist"
"$py" deploy/check_metric_names.py "$work/metrics.txt" deploy/grafana/dashboards/posebridge.json deploy/prometheus/alerts.yml

say "kubernetes manifests"
"$py" deploy/check_k8s.py deploy/k8s "$bin" deploy/compose.yaml

# The layout carries both runtimes (deploy/docker/openvino_libs.sh): the backend the
# default did not load serves from it as well, its library found in the layout.
backend=$(curl -sf "127.0.0.1:$http/v1/models" | "$py" -c 'import json,sys; print(json.load(sys.stdin)["models"][0]["backend"])')
other=openvino; [ "$backend" = openvino ] && other=onnxruntime
say "the other backend from the layout: $other (the default is $backend)"
http2=$(free_port); grpc2=$(free_port); teleop2=$(free_port)
start_layout "$work/service-$other.log" --backend "$other" \
  --http-addr "127.0.0.1:$http2" --grpc-addr "127.0.0.1:$grpc2" --teleop-addr "127.0.0.1:$teleop2"
pid2=$started
ready_from_layout "$pid2" "$work/service-$other.log" "$http2"
served=$(curl -sf "127.0.0.1:$http2/v1/models" | "$py" -c 'import json,sys; print(json.load(sys.stdin)["models"][0]["backend"])')
[ "$served" = "$other" ] || fail "/v1/models says $served, not $other"
kill -TERM "$pid2"; wait "$pid2" || fail "the $other service exited non-zero after SIGTERM"

kill -TERM "$pid"
for _ in $(seq 1 100); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
kill -0 "$pid" 2>/dev/null && fail "the service did not stop on SIGTERM"
wait "$pid" || fail "the service exited non-zero after SIGTERM"
say "all checks passed"
