#!/usr/bin/env bash
# Sets up the machine, builds `tandem`, and runs the main job on the example
# trial that ships in examples/: the full HIT-ITVT decision flow (events as
# JSON lines), the posteriors of the IT tree (first rows of the CSV), and the
# paper's experiment on the simulated workcell (figures in target/figures).
# (The live dashboard is scripts/run.sh.)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

need_rust
log "cargo build --release"
cargo build --release --locked -p tandem-server
tandem=target/release/tandem

log "tandem itvt --cell examples/cell.toml --input examples/trial.csv"
"$tandem" itvt --cell examples/cell.toml --input examples/trial.csv

log "tandem track --tree examples/it_tree.json --input examples/trial.csv (first rows)"
"$tandem" track --tree examples/it_tree.json --input examples/trial.csv | head -n 8

log "tandem eval --system all --trials 20 --seed 1 --plots target/figures"
"$tandem" eval --system all --trials 20 --seed 1 --plots target/figures
