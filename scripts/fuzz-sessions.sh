#!/usr/bin/env bash
# Many more hostile session and rosbag2 files than the test command runs:
# the mutation test of server/src/mutation_tests.rs, with CASES
# cases (default 100000) from SEED (default: the time), under its memory cap.
# A failure prints the case, what was mutated and which reader panicked or
# ran out of memory; rerun it with the same SEED.
#
# Usage: scripts/fuzz-sessions.sh [CASES] [SEED]
set -euo pipefail
cd "$(dirname "$0")/.."
cases="${1:-100000}"
seed="${2:-$(date +%s)}"
echo "fuzzing session files: $cases cases, seed $seed"
TANDEM_MUTATION_CASES="$cases" TANDEM_MUTATION_SEED="$seed" \
    cargo test --release -p tandem-server --bin tandem mutation_tests -- --nocapture
