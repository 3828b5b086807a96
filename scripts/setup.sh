#!/usr/bin/env bash
# Installs what Tandem needs to build and test on a fresh Debian 12 machine.
# Idempotent: run it as often as you like. The other scripts call it first.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

need_rust
ensure_wasm_target
log "toolchain: $(cargo --version); wasm32 via $WASM_TOOLCHAIN"
