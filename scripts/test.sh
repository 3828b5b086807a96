#!/usr/bin/env bash
# Sets up the machine (toolchains, Chromium, the UI bundle), then runs every
# check and every test of the workspace: formatting, clippy (natively and for
# the wasm32 UI), the unit, property, end-to-end and browser tests, and the
# native-versus-wasm determinism check.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

# A CI build compiles once: incremental caches would only fill the disk
# (gigabytes over the feature sets the tests build).
export CARGO_INCREMENTAL=0

bash scripts/setup.sh
need_rust
ensure_wasm_target

log "cargo fmt --check"
cargo fmt --all --check

# The tests inject faults (a panicking control step, a failed ROS node) into
# a test build of the server: `fault-injection`, never in a build that
# drives a robot. Clippy checks both builds.
TEST_FEATURES=(--features tandem-server/fault-injection)

log "cargo clippy --all-targets -- -D warnings"
cargo clippy --workspace --exclude tandem-web --all-targets --locked "${TEST_FEATURES[@]}" -- -D warnings
cargo clippy -p tandem-server --all-targets --locked -- -D warnings

log "clippy of the UI for wasm32 ($WASM_TOOLCHAIN)"
if [ "$WASM_TOOLCHAIN" = rustup ]; then
    wasm_cargo clippy -p tandem-web --locked -- -D warnings
else
    wasm_cargo check -p tandem-web --locked # Debian's rustc-web has no clippy
fi

log "cargo test --workspace (the UI is tested in Chromium: tests/browser.rs)"
cargo test --workspace --exclude tandem-web --locked "${TEST_FEATURES[@]}"

# The ROS 2 Humble build: its controller_manager_msgs and Marker layouts
# differ from Jazzy's, and these tests write them field by field.
log "the ROS 2 Humble build's message layouts"
cargo test -p tandem-server --no-default-features --features ros-humble --bin tandem --locked ros::msgs

log "the camera detector (detector/tests, pytest; DDS on loopback)"
detector_tests="ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST target/detector-venv/bin/python -m pytest -q -p no:cacheprovider detector/tests"
if unshare -n sh -c 'ip link set lo up' 2>/dev/null; then
    unshare -n sh -c "ip link set lo up && $detector_tests"
else
    sh -c "$detector_tests"
fi

log "same decisions natively and in wasm"
bash scripts/wasm-determinism.sh

log "target/ holds $(du -sh target | cut -f1) ($(df -h --output=avail . | tail -1 | tr -d ' ') free)"
