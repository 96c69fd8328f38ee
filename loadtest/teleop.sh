#!/usr/bin/env bash
# Per-stream end-to-end latency of the teleop stream (issue 6): 1, 2 and 4 concurrent
# streams at 30 fps each, with ROI tracking and with the detector on every frame, against
# one fresh server on loopback (defaults), all in one run. Latency is measured by the
# client from just before a frame is sent to its command's arrival.
# Usage: loadtest/teleop.sh [seconds-per-point]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-10}"
cargo build --release --locked --bin posebridge --example teleop_client >/dev/null
bin=target/release/posebridge
client=target/release/examples/teleop_client
out=target/teleop
mkdir -p "$out"
$bin serve --http-addr 127.0.0.1:18282 --grpc-addr 127.0.0.1:18283 --teleop-addr 127.0.0.1:18284 \
  > "$out/server.log" 2>&1 &
pid=$!
trap 'kill -TERM $pid 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do curl -sf 127.0.0.1:18282/readyz >/dev/null && break; sleep 0.1; done
echo "| streams | ROI | frames sent | commands | dropped | tracked | p50 ms (mean of streams) | p99 ms (worst stream) | server p50 / p99 ms |"
echo "|---|---|---|---|---|---|---|---|---|"
for streams in 1 2 4; do
  for mode in tracking detect; do
    flag=""; [ "$mode" = detect ] && flag="--detect-every-frame"
    # shellcheck disable=SC2086
    $client --addr http://127.0.0.1:18284 --inference http://127.0.0.1:18283 --streams "$streams" --fps 30 --seconds "$secs" \
      --quiet --json $flag > "$out/$streams-$mode.json"
    python3 - "$out/$streams-$mode.json" "$streams" "$mode" <<'PY'
import json, sys
rows = json.load(open(sys.argv[1]))
s = lambda k: sum(r[k] for r in rows)
p50 = sum(r["p50_ms"] for r in rows) / len(rows)
p99 = max(r["p99_ms"] for r in rows)
roi = "tracked" if sys.argv[3] == "tracking" else "detector every frame"
sp50 = sum(r["server_p50_ms"] for r in rows) / len(rows)
sp99 = max(r["server_p99_ms"] for r in rows)
print(f"| {sys.argv[2]} | {roi} | {s('sent')} | {s('commands')} | {s('dropped')} | {s('tracked')} | {p50:.1f} | {p99:.1f} | {sp50:.1f} / {sp99:.1f} |")
PY
  done
done
