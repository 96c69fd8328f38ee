#!/usr/bin/env bash
# Per-stream end-to-end latency of the teleop stream (issues 6 and 18): 1, 2 and 4
# concurrent streams at 30 fps each, with ROI tracking and with the detector on every
# frame, against two servers on loopback side by side in one run: `before`, streams on the
# REST pool (`--teleop-threads 0`, the path before the teleop lane), and `after`, the
# defaults (the lane). The two alternate point by point, so load from the shared machine
# falls on both alike. Latency is measured by the client from just before a frame is sent
# to its command's arrival. Extra serve flags for both (e.g. `--backend openvino`) come
# from TELEOP_FLAGS.
# Usage: loadtest/teleop.sh [seconds-per-point]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-10}"
# The same build as `make bench-compare`'s (whole workspace): a narrower one unifies features
# differently and rebuilds every dependency.
cargo build --release --locked --workspace --bins --example teleop_client >/dev/null
bin=target/release/posebridge
client=target/release/examples/teleop_client
out=target/teleop
mkdir -p "$out"
pids=()
trap 'for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done' EXIT
serve() { # name port-base flags...
  local name=$1 base=$2; shift 2
  # shellcheck disable=SC2086
  $bin serve --http-addr 127.0.0.1:$base --grpc-addr 127.0.0.1:$((base + 1)) \
    --teleop-addr 127.0.0.1:$((base + 2)) ${TELEOP_FLAGS:-} "$@" > "$out/server-$name.log" 2>&1 &
  pids+=($!)
  for _ in $(seq 1 300); do curl -sf 127.0.0.1:$base/readyz >/dev/null && return; sleep 0.2; done
  echo "server $name not ready" >&2; exit 1
}
serve before 18282 --teleop-threads 0
serve after 18292
echo "| streams | ROI | server | frames sent | commands | dropped | tracked | p50 ms (mean of streams) | p99 ms (worst stream) | server p50 / p99 ms |"
echo "|---|---|---|---|---|---|---|---|---|---|"
for streams in 1 2 4; do
  for mode in tracking detect; do
    flag=""; [ "$mode" = detect ] && flag="--detect-every-frame"
    for side in before after; do
      base=18282; [ "$side" = after ] && base=18292
      # shellcheck disable=SC2086
      $client --addr http://127.0.0.1:$((base + 2)) --inference http://127.0.0.1:$((base + 1)) \
        --streams "$streams" --fps 30 --seconds "$secs" --quiet --json $flag > "$out/$streams-$mode-$side.json"
      python3 - "$out/$streams-$mode-$side.json" "$streams" "$mode" "$side" <<'PY'
import json, sys
rows = json.load(open(sys.argv[1]))
s = lambda k: sum(r[k] for r in rows)
p50 = sum(r["p50_ms"] for r in rows) / len(rows)
p99 = max(r["p99_ms"] for r in rows)
roi = "tracked" if sys.argv[3] == "tracking" else "detector every frame"
side = "before (pool)" if sys.argv[4] == "before" else "after (lane)"
sp50 = sum(r["server_p50_ms"] for r in rows) / len(rows)
sp99 = max(r["server_p99_ms"] for r in rows)
print(f"| {sys.argv[2]} | {roi} | {side} | {s('sent')} | {s('commands')} | {s('dropped')} | {s('tracked')} | {p50:.1f} | {p99:.1f} | {sp50:.1f} / {sp99:.1f} |")
PY
    done
  done
done
