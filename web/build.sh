#!/usr/bin/env bash
# Builds the page's WebAssembly into web/www/pkg (wasm-bindgen --target web)
# and copies the bundled Motorcycle pair into web/www/samples. Serve web/www
# with any static server: python3 -m http.server -d web/www
set -euo pipefail
cd "$(dirname "$0")/.."
need() { command -v "$1" >/dev/null || { echo "web/build.sh: $1 is missing ($2)" >&2; exit 1; }; }
need wasm-bindgen "cargo install wasm-bindgen-cli --version $(cargo pkgid wasm-bindgen | sed 's/.*@//')"
rustup target list --installed | grep -qx wasm32-unknown-unknown ||
    { echo "web/build.sh: rustup target add wasm32-unknown-unknown" >&2; exit 1; }
cargo build --release --target wasm32-unknown-unknown -p mcstereo-web
wasm-bindgen --target web --no-typescript --out-dir web/www/pkg \
    target/wasm32-unknown-unknown/release/mcstereo_web.wasm
mkdir -p web/www/samples
cp assets/motorcycle/im0.png assets/motorcycle/im1.png web/www/samples/
