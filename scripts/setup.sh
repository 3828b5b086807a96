#!/usr/bin/env bash
# Installs what Tandem needs to build and test on a fresh Debian 12 machine,
# and builds the operator UI into static/pkg. Idempotent: run it as often as
# you like. The other scripts call it first.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

need_rust
ensure_wasm_target
ensure_browser
ensure_python_env
ensure_node_packages
ensure_ros_env
ensure_detector_env
log "toolchain: $(cargo --version); wasm32 via $WASM_TOOLCHAIN"
bash scripts/build-web.sh
