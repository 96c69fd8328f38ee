#!/usr/bin/env bash
# Schemathesis against the live server: the committed OpenAPI document (docs/openapi.json,
# the one /openapi.json serves) with every check, on bounded examples, so that the document
# is exact (what it allows is accepted, what it refuses is refused, and every response
# matches it). Needs the venv (`make schemathesis-venv`) and a built binary.
# Usage: tools/schemathesis.sh [binary]   (default target/debug/posebridge)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/debug/posebridge}
st=tools/.venv-schemathesis/bin/schemathesis
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
http=$(free_port) grpc=$(free_port) teleop=$(free_port)
log=$(mktemp -d)
# With a key, as deployed: schemathesis sends it on every request, and its ignored_auth
# check sends requests without it and expects the documented 401.
token=$("$bin" keys create --file "$log/keys.toml" --id schemathesis --scopes 'infer,admin,estop,teleop:*' 2>/dev/null)
printf '[auth]\nkeys_file = "%s"\n' "$log/keys.toml" > "$log/config.toml"
POSEBRIDGE_CONFIG="$log/config.toml" "$bin" serve --workers 1 --http-addr "127.0.0.1:$http" --grpc-addr "127.0.0.1:$grpc" \
  --teleop-addr "127.0.0.1:$teleop" > "$log/server.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null || true; wait $server 2>/dev/null || true' EXIT
for _ in $(seq 1 120); do
  "$bin" probe --url "http://127.0.0.1:$http/readyz" --timeout-ms 500 2>/dev/null && break
  kill -0 $server 2>/dev/null || { cat "$log/server.log"; exit 1; }
  sleep 0.5
done
# Bounded: a fixed seed and a few examples per operation keep this well under a minute;
# one worker, because the server's 429 backpressure is not what is being checked here.
"$st" --config-file tools/schemathesis/schemathesis.toml run "http://127.0.0.1:$http/openapi.json" \
  --checks all -H "Authorization: Bearer $token" --max-examples "${SCHEMATHESIS_EXAMPLES:-100}" --seed 13 --workers 1 \
  --request-timeout 10 --no-shrink --suppress-health-check all \
  --report junit --report-dir "$log/report"
echo "schemathesis: ok (server log $log/server.log)"
