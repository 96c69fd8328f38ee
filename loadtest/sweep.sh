#!/usr/bin/env bash
# Measures server configurations side by side in one run (issue 3): for each, the bare
# sessions' in-process limit (`posebridge bench`), then a closed-loop concurrency sweep
# against a fresh server on loopback. Results: target/sweep/*.json and a markdown table.
# Usage: loadtest/sweep.sh [seconds-per-point]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-4}"
out=target/sweep
mkdir -p "$out"
bin=target/release/posebridge
lt=target/release/posebridge-loadtest
port=18181
configs=(
  "batch-off_1w_2t_global-spin|--max-batch 1 --workers 1 --intra-threads 2 --thread-pool global --spinning true"
  "batch-off_2w_2t_global-spin|--max-batch 1 --workers 2 --intra-threads 2 --thread-pool global --spinning true"
  "batch4-greedy_2w_2t_global-spin|--max-batch 4 --max-queue-delay-ms 0 --workers 2 --intra-threads 2 --thread-pool global --spinning true"
  "batch4-greedy_2w_2t_global|--max-batch 4 --max-queue-delay-ms 0 --workers 2 --intra-threads 2 --thread-pool global --spinning false"
  "batch-off_2w_1t_session|--max-batch 1 --workers 2 --intra-threads 1 --thread-pool per-session --spinning false"
  "batch4-greedy_2w_1t_session|--max-batch 4 --max-queue-delay-ms 0 --workers 2 --intra-threads 1 --thread-pool per-session --spinning false"
  "batch4-5ms_1w_2t_session|--max-batch 4 --max-queue-delay-ms 5 --workers 1 --intra-threads 2 --thread-pool per-session --spinning false"
  "batch8-2ms_2w_1t_session|--max-batch 8 --max-queue-delay-ms 2 --workers 2 --intra-threads 1 --thread-pool per-session --spinning false"
)
for entry in "${configs[@]}"; do
  name="${entry%%|*}"; flags="${entry#*|}"
  # shellcheck disable=SC2086
  $bin bench --rounds 3 --seconds "$secs" --concurrency 2 $flags 2>/dev/null > "$out/$name.bench.txt"
  # shellcheck disable=SC2086
  $bin serve --http-addr 127.0.0.1:$port $flags > "$out/$name.log" 2>&1 &
  pid=$!
  for _ in $(seq 1 100); do curl -sf 127.0.0.1:$port/readyz >/dev/null && break; sleep 0.1; done
  $lt --url http://127.0.0.1:$port --duration "$secs" --warmup 1 --label "$name" \
    --out "$out/$name.json" --svg "$out/$name.svg" closed --concurrency 1,2,4,8,16 2>/dev/null
  kill -TERM $pid; wait $pid || true
done
python3 - "$out" "${configs[@]}" <<'PY'
import json, re, sys
out, configs = sys.argv[1], sys.argv[2:]
print("| configuration | bare single ms | bare fps (2 threads) | " + " | ".join(f"c={c} fps / p99 ms" for c in (1, 2, 4, 8, 16)) + " | best / bare |")
print("|---|---|---|" + "---|" * 5 + "---|")
for entry in configs:
    name, flags = entry.split("|", 1)
    bench = open(f"{out}/{name}.bench.txt").read()
    single = float(re.search(r"\| bare ONNX sessions \| – \| [\d.]+ \| [\d.]+ \| – \| ([\d.]+) \|", bench).group(1))
    bare_fps = float(re.search(r"\| bare ONNX sessions \(\d+ threads\) \| ([\d.]+) \|", bench).group(1))
    runs = json.load(open(f"{out}/{name}.json"))["runs"]
    cells = [f"{r['throughput']:.1f} / {r['ok_latency_ms']['p99']:.0f}" for r in runs]
    best = max(r["throughput"] for r in runs)
    print(f"| `{flags}` | {single:.1f} | {bare_fps:.1f} | " + " | ".join(cells) + f" | {best / bare_fps:.2f} |")
PY
