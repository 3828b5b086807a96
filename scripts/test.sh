#!/usr/bin/env bash
# Sets up the machine, then runs every check and every test of the workspace:
# formatting, clippy, the unit, property and end-to-end tests, and the wasm32
# build of the tracker crate (the browser runs the same code).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

need_rust
ensure_wasm_target

log "cargo fmt --check"
cargo fmt --all --check

log "cargo clippy --all-targets -- -D warnings"
cargo clippy --workspace --all-targets --locked -- -D warnings

log "wasm32 build of tandem-shared ($WASM_TOOLCHAIN)"
wasm_cargo build -p tandem-shared --locked

log "cargo test --workspace"
cargo test --workspace --locked

log "same decisions natively and in wasm"
bash scripts/wasm-determinism.sh
