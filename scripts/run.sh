#!/usr/bin/env bash
# The main job: installs only what the dashboard needs (the Rust toolchain,
# the wasm32 target, wasm-bindgen, wasm-opt), builds the UI bundle and
# `tandem`, and runs the live dashboard on the embedded simulated workcell.
# Open the URL it prints; sign in as operator with the token on its second
# line. Ctrl-C holds the robot where it is (its position target stays put),
# tells the clients, then stops the server.
#
# Extra arguments go to `tandem serve` (e.g. --bind 127.0.0.1:9000 --seed 3).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

bash scripts/setup.sh --dashboard
bash scripts/build-web.sh
log "cargo build --release"
cargo build --release --locked -p tandem-server
log "tandem serve (Ctrl-C to stop)"
exec target/release/tandem serve "$@"
