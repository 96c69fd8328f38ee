#!/usr/bin/env bash
# One teleop stream at 30 fps (ROI tracking), two builds side by side in one run: BEFORE (a
# posebridge binary, e.g. main's) and this tree's target/release/posebridge, each on ONNX
# Runtime and on OpenVINO, alternating point by point for ROUNDS rounds, so load from the
# shared machine falls on both alike. Prints: round, build, backend, p50, p99 (client, ms),
# server p50 / p99 ms, frames sent, dropped.
# Usage: BEFORE=/work/main/target/release/posebridge loadtest/teleop_ab.sh [seconds] [rounds]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-10}" rounds="${2:-3}"
before="${BEFORE:?BEFORE=path of the posebridge binary to compare against}"
after=target/release/posebridge
client=target/release/examples/teleop_client
out=target/teleop-ab
mkdir -p "$out"
pids=()
trap 'for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done' EXIT
serve() { # bin port-base flags...
  local bin=$1 base=$2; shift 2
  "$bin" serve --http-addr 127.0.0.1:$base --grpc-addr 127.0.0.1:$((base + 1)) \
    --teleop-addr 127.0.0.1:$((base + 2)) "$@" > "$out/server-$base.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 1 600); do curl -sf 127.0.0.1:$base/readyz >/dev/null && return; sleep 0.2; done
  echo "server on $base not ready" >&2; exit 1
}
serve "$before" 18700 --backend onnxruntime
serve "$after" 18710 --backend onnxruntime
serve "$before" 18720 --backend openvino
serve "$after" 18730 --backend openvino
names=([18700]="before onnxruntime" [18710]="after onnxruntime" [18720]="before openvino" [18730]="after openvino")
for round in $(seq 1 "$rounds"); do
  for base in 18700 18710 18720 18730; do
    $client --addr http://127.0.0.1:$((base + 2)) --inference http://127.0.0.1:$((base + 1)) \
      --streams 1 --fps 30 --seconds "$secs" --quiet --json | tail -1 |
      python3 -c "import json,sys; r=json.load(sys.stdin)[0]; print('$round ${names[$base]}', r['p50_ms'], r['p99_ms'], round(r['server_p50_ms'], 1), round(r['server_p99_ms'], 1), r['sent'], r['dropped'])"
  done
done
