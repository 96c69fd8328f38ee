#!/usr/bin/env bash
# Copies the browser modules the operator console uses from console/node_modules (npm ci
# against console/package-lock.json) into console/vendor/, with their licences. The
# vendored copies are committed, so `cargo build` embeds them without npm; this script
# refreshes them (`make console-vendor`) or, with --check, fails when the committed copies
# differ from what the lockfile installs (`make test`).
set -euo pipefail
cd "$(dirname "$0")/../console"
mode="${1:-write}"
npm ci --ignore-scripts --no-audit --no-fund --loglevel=error >/dev/null
out=vendor
if [ "$mode" = "--check" ]; then
  out="$(mktemp -d)"
  trap 'rm -rf "$out"' EXIT
fi
three=node_modules/three
urdf=node_modules/urdf-loader
rm -rf "$out/three" "$out/urdf-loader"
mkdir -p "$out/three/examples/jsm/loaders" "$out/three/examples/jsm/controls" "$out/urdf-loader/src"
cp "$three/LICENSE" "$three/build/three.module.min.js" "$three/build/three.core.min.js" "$out/three/"
cp "$three/examples/jsm/loaders/STLLoader.js" "$three/examples/jsm/loaders/ColladaLoader.js" \
  "$three/examples/jsm/loaders/TGALoader.js" "$out/three/examples/jsm/loaders/"
cp "$three/examples/jsm/controls/OrbitControls.js" "$out/three/examples/jsm/controls/"
cp "$urdf/src/URDFLoader.js" "$urdf/src/URDFClasses.js" "$out/urdf-loader/src/"
# urdf-loader's npm package carries no LICENSE file; its package.json says Apache-2.0.
version="$(node -p "require('./$urdf/package.json').version")"
licence="$(node -p "require('./$urdf/package.json').license")"
{
  echo "urdf-loader $version (npm), $licence, Copyright Garrett Johnson and contributors."
  echo "The npm package ships no licence file; the text of the licence follows."
  echo
  # Debian's base-files ships the text.
  cat /usr/share/common-licenses/Apache-2.0
} > "$out/urdf-loader/LICENSE"
echo "three $(node -p "require('./$three/package.json').version") (npm), $(node -p "require('./$three/package.json').license")" > "$out/three/VERSION"
echo "urdf-loader $version (npm), $licence" > "$out/urdf-loader/VERSION"
if [ "$mode" = "--check" ]; then
  diff -r "$out/three" vendor/three && diff -r "$out/urdf-loader" vendor/urdf-loader \
    || { echo "console/vendor differs from console/package-lock.json: run make console-vendor" >&2; exit 1; }
fi
