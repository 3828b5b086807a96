#!/usr/bin/env bash
# Installs what Tandem needs on a fresh Debian 12 machine with Rust
# (rustup). Idempotent: run it as often as you like.
#
#   bash scripts/setup.sh --dashboard   the toolchain, the wasm32 target and the UI
#                                       build's tools (wasm-opt, brotli): what
#                                       `scripts/run.sh` needs (it calls this)
#   bash scripts/setup.sh --tests       the test rig too (`scripts/test.sh` calls this):
#                                       Chromium, the Python and npm packages the tests
#                                       check against, R with lme4 and lmerTest (the
#                                       statistics' oracle), the ROS 2 peer, mold (and
#                                       sccache with TANDEM_SCCACHE=1)
#   bash scripts/setup.sh --detector    the camera detector, in target/detector-venv
#   bash scripts/setup.sh               all of these, then the UI bundle
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

what=${1:-all}
case "$what" in
    --dashboard | --tests | --detector | all) ;;
    *) die "usage: bash scripts/setup.sh [--dashboard | --tests | --detector]" ;;
esac

need_rust
ensure_wasm_target
if [ "$what" != --detector ]; then
    ensure_web_tools >/dev/null
fi
if [ "$what" = --tests ] || [ "$what" = all ]; then
    ensure_build_tools
    ensure_browser
    ensure_python_env
    ensure_stats_oracles
    ensure_node_packages
    ensure_ros_env
fi
if [ "$what" != --dashboard ]; then
    ensure_detector_env
fi
log "toolchain: $(cargo --version); wasm32 via $WASM_TOOLCHAIN"
if [ "$what" = all ]; then
    bash scripts/build-web.sh
fi
