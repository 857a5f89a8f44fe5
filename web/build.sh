#!/usr/bin/env bash
# Builds the page's WebAssembly into web/www/pkg (wasm-bindgen --target web)
# and copies the bundled Motorcycle pair into web/www/samples. Serve web/www
# with any static server: python3 -m http.server -d web/www
#
#   web/build.sh threads   also the threaded build, web/www/pkg-threads, which
#                          the page takes where it is cross-origin isolated:
#                          rayon on Web Workers (wasm-bindgen-rayon), with the
#                          nightly toolchain and its rust-src (std rebuilt
#                          with atomics)
set -euo pipefail
cd "$(dirname "$0")/.."
need() { command -v "$1" >/dev/null || { echo "web/build.sh: $1 is missing ($2)" >&2; exit 1; }; }
need wasm-bindgen "cargo install wasm-bindgen-cli --version $(cargo pkgid wasm-bindgen | sed 's/.*@//')"
rustup target list --installed | grep -qx wasm32-unknown-unknown ||
    { echo "web/build.sh: rustup target add wasm32-unknown-unknown" >&2; exit 1; }
cargo build --release --target wasm32-unknown-unknown -p mcstereo-web
wasm-bindgen --target web --no-typescript --out-dir web/www/pkg \
    target/wasm32-unknown-unknown/release/mcstereo_web.wasm
if [ "${1:-}" = threads ]; then
    rustup component list --toolchain nightly --installed | grep -q '^rust-src' ||
        { echo "web/build.sh: rustup component add rust-src --toolchain nightly" >&2; exit 1; }
    # RUSTFLAGS replaces .cargo/config.toml's, hence getrandom's cfg again.
    # The link of the page's crate alone takes a shared, imported memory (of
    # up to 4 GiB, not lld's 1) and the thread-local storage exports that
    # wasm-bindgen's threads need.
    link=(--shared-memory --import-memory --max-memory=4294967296 --export=__wasm_init_tls
        --export=__tls_size --export=__tls_align --export=__tls_base)
    RUSTFLAGS='-C target-feature=+atomics,+bulk-memory -C link-arg=--max-memory=4294967296 --cfg getrandom_backend="wasm_js"' \
        cargo +nightly rustc -Z build-std=panic_abort,std --target wasm32-unknown-unknown \
        --release -p mcstereo-web --features threads --target-dir target/wasm-threads \
        --crate-type cdylib -- "${link[@]/#/-Clink-arg=}"
    wasm-bindgen --target web --no-typescript --out-dir web/www/pkg-threads \
        target/wasm-threads/wasm32-unknown-unknown/release/mcstereo_web.wasm
fi
mkdir -p web/www/samples
cp assets/motorcycle/im0.png assets/motorcycle/im1.png web/www/samples/
