#!/usr/bin/env bash
# Sets up the test rig, then runs every check and every test of the
# workspace: formatting, clippy (natively and for the wasm32 UI), the unit,
# property, end-to-end and browser tests (the UI's pure logic, tandem-view,
# among them), the camera detector's tests and the native-versus-wasm
# determinism check. It ends with a timing table of every step and every
# test binary (printed even when a step fails). docs/development.md says
# what each step is for.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh
timing_start

step "setup: the toolchains and the UI build's tools" bash scripts/setup.sh --dashboard
need_rust
ensure_wasm_target
use_test_build

# The test rig (apt, pip, npm: downloads and unpacking, mostly) installs in
# the background while the UI bundle compiles; the native builds wait for
# it (they link with its mold).
mkdir -p target
setup_started=$(now_ms)
bash scripts/setup.sh --tests > target/setup-tests.log 2>&1 &
setup_pid=$!
test_rig_ready() {
    local status=0
    wait "$setup_pid" || status=$?
    cat target/setup-tests.log >&2
    note_time "  (the test rig's setup took, beside the UI build)" \
        "$(awk -v ms=$(($(now_ms) - setup_started)) 'BEGIN { printf "%.1f", ms / 1000 }')"
    return "$status"
}

# The tests inject faults (a panicking control step, a failed ROS node) into
# a test build of the server: `fault-injection`, never in a build that
# drives a robot. The Humble build below is the one without it.
TEST_FEATURES=(--features tandem-server/fault-injection)

step "cargo fmt --check" cargo fmt --all --check
# The UI bundle is built by rustc as it ships, and is also clippy's pass
# over the UI crate (scripts/lint-then-rustc.sh says why and how).
step "build + clippy: the UI bundle (wasm32, profile web)" \
    env RUSTC_WORKSPACE_WRAPPER="$PWD/scripts/lint-then-rustc.sh" bash scripts/build-web.sh
step "setup: the test rig, waited for after the UI build" test_rig_ready
# Every build below is also clippy's pass over what it compiles (use_test_build).
step "build + clippy: workspace with fault-injection, all targets" \
    cargo test --workspace --exclude tandem-web --all-targets --no-run --locked "${TEST_FEATURES[@]}"
# The ROS 2 Humble build: its controller_manager_msgs and Marker layouts
# differ from Jazzy's, and these tests write them field by field. It is
# also the build without fault-injection, so clippy sees that code too.
step "build + clippy: ROS 2 Humble, without fault-injection" \
    cargo test -p tandem-server --no-default-features --features ros-humble --bin tandem --no-run --locked
# Debian's wasm toolchain has no clippy: the UI crate is linted natively.
if [ "$WASM_TOOLCHAIN" != rustup ]; then
    step "build + clippy: the UI crate natively (Debian's wasm32 rustc has no clippy)" \
        cargo build -p tandem-web --lib --locked
fi

step "tests: workspace (unit, property, end-to-end, browser, the UI's logic)" \
    timed_cargo_test --workspace --exclude tandem-web --locked "${TEST_FEATURES[@]}"
step "tests: the ROS 2 Humble message layouts" \
    cargo test -p tandem-server --no-default-features --features ros-humble --bin tandem --locked ros::msgs

detector_tests="ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST target/detector-venv/bin/python -m pytest -q -p no:cacheprovider detector/tests"
if unshare -n sh -c 'ip link set lo up' 2>/dev/null; then
    step "tests: the camera detector (pytest, DDS on loopback)" unshare -n sh -c "ip link set lo up && $detector_tests"
else
    step "tests: the camera detector (pytest, DDS on loopback)" sh -c "$detector_tests"
fi

step "tests: same decisions natively and in wasm" env TANDEM_NATIVE=target/debug/tandem bash scripts/wasm-determinism.sh

log "target/ holds $(du -sh target | cut -f1) ($(df -h --output=avail . | tail -1 | tr -d ' ') free)"
