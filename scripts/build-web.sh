#!/usr/bin/env bash
# Builds the operator UI (web/, Leptos) into static/pkg/, where `tandem
# serve` serves it: cargo for wasm32, then wasm-bindgen at exactly the
# version in Cargo.lock (installed once into ~/.cache/tandem).
#
# wasm-opt is not used: Debian's binaryen 108 breaks wasm-bindgen's output,
# and the bundle loads in well under a second on loopback without it.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

need_rust
ensure_wasm_target
bindgen=$(ensure_wasm_bindgen)

log "building the UI (wasm32, profile web, via $WASM_TOOLCHAIN)"
wasm_cargo build --profile web -p tandem-web --locked
case "$WASM_TOOLCHAIN" in
    rustup) wasm=target/wasm32-unknown-unknown/web/tandem_web.wasm ;;
    debian) wasm=target/wasm-debian/wasm32-unknown-unknown/web/tandem_web.wasm ;;
esac
rm -rf static/pkg
"$bindgen" --target web --no-typescript --out-dir static/pkg "$wasm"
log "UI bundle: $(du -h static/pkg/tandem_web_bg.wasm | cut -f1) in static/pkg"
