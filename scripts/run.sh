#!/usr/bin/env bash
# The main job: sets up (toolchains, the UI bundle), builds `tandem`, and
# runs the live dashboard on the embedded simulated workcell. Open the URL
# it prints; sign in as operator with the token on its second line. Ctrl-C
# stops it (the robot is commanded to zero velocity first).
#
# Extra arguments go to `tandem serve` (e.g. --bind 127.0.0.1:9000 --seed 3).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

bash scripts/setup.sh
log "cargo build --release"
cargo build --release --locked -p tandem-server
log "tandem serve (Ctrl-C to stop)"
exec target/release/tandem serve "$@"
