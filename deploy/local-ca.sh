#!/usr/bin/env bash
# Makes what the compose stack needs to serve with TLS and keys, in deploy/local/ (git-ignored):
# a local CA, a server certificate for localhost/posebridge, a client certificate for a robot
# controller (mutual TLS), a keys file with one key per role, and config.toml.
# Usage: deploy/local-ca.sh [POSEBRIDGE_BINARY]   (default: target/release/posebridge, else cargo run)
# The tokens are printed once; they are not stored (only their SHA-256 is, in keys.toml).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out="$root/deploy/local"
bin="${1:-$root/target/release/posebridge}"
keys() { if [ -x "$bin" ]; then "$bin" keys "$@"; else (cd "$root" && cargo run --quiet --release -- keys "$@"); fi; }
command -v openssl >/dev/null || { echo "local-ca: needs openssl" >&2; exit 1; }
mkdir -p "$out"
cd "$out"
umask 077
if [ ! -f ca.crt ]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 365 \
    -subj "/CN=posebridge local CA" -keyout ca.key -out ca.crt 2>/dev/null
fi
issue() { # name cn extensions
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$2" \
    -keyout "$1.key" -out "$1.csr" 2>/dev/null
  openssl x509 -req -in "$1.csr" -CA ca.crt -CAkey ca.key -CAcreateserial -days 90 \
    -extfile <(printf '%s\n' "$3") -out "$1.crt" 2>/dev/null
  rm -f "$1.csr"
}
issue server posebridge "subjectAltName=DNS:localhost,DNS:posebridge,IP:127.0.0.1
extendedKeyUsage=serverAuth"
issue robot-so101 robot-so101 "extendedKeyUsage=clientAuth"
if [ ! -f keys.toml ]; then
  : > keys.toml
  for k in "operator infer" "controller-so101 teleop:so101" "safety estop" "ops admin,infer"; do
    set -- $k
    echo "$1 ($2): $(keys create --file keys.toml --id "$1" --scopes "$2" 2>/dev/null)"
  done
  # The robot certificate authenticates as its own key, without a token.
  cat >> keys.toml <<TOML

[[key]]
id = "robot-so101"
scopes = ["teleop:so101"]
secret_sha256 = "$(head -c 32 /dev/urandom | sha256sum | cut -d' ' -f1)"
cert_cn = "robot-so101"
TOML
fi
cat > config.toml <<'TOML'
# Written by deploy/local-ca.sh for deploy/compose.yaml.
[server]
http_addr = "0.0.0.0:8080"
grpc_addr = "0.0.0.0:50051"
teleop_addr = "0.0.0.0:50052"
metrics_addr = "0.0.0.0:9102"

[auth]
keys_file = "/etc/posebridge/keys.toml"

[tls]
cert_file = "/etc/posebridge/server.crt"
key_file = "/etc/posebridge/server.key"
client_ca_file = "/etc/posebridge/ca.crt"
client_cert_optional = true

[logging]
format = "json"
TOML
# The container runs as an unprivileged user: let it read what it needs.
chmod 0644 ca.crt server.crt robot-so101.crt config.toml
# (A local stack: the key and keys file stay in this git-ignored folder; k8s uses Secrets.)
chmod 0644 server.key keys.toml
echo "local-ca: wrote $out (CA ca.crt, server.crt, robot-so101.crt, keys.toml, config.toml)"
