#!/usr/bin/env bash
# RUSTC_WORKSPACE_WRAPPER of the test command's UI bundle build: clippy's
# pass over the UI crate, then rustc's own build of it, so that the bundle
# the tests load is the one `scripts/run.sh` ships.
#
# Why not clippy-driver as the wrapper, as the native builds have it:
# clippy-driver compiles with MIR optimisations off, and a bundle it built
# read recordings slowly enough to fail the browser tests. Why not
# `cargo clippy` for wasm32: check mode recompiles every dependency (its
# proc macros, Leptos, web-sys) a second time, about 6 minutes on 2 cores,
# where this pass reuses the bundle's and costs the UI crate's analysis.
#
# Cargo calls this as `lint-then-rustc.sh RUSTC ARGS...`. For the UI crate
# it first runs clippy-driver with the same ARGS, warnings denied, emitting
# only metadata into a scratch folder and no artifact notices (cargo must
# hear only of rustc's own outputs); then it runs RUSTC ARGS unchanged. The
# workspace's other crates are linted natively, and only built here.
set -euo pipefail
rustc=$1
shift
case " $* " in
*" --crate-name tandem_web "*) ;;
*) exec "$rustc" "$@" ;;
esac

clippy="$(dirname "$(rustup which cargo 2>/dev/null || command -v cargo)")/clippy-driver"
scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
lint=()
skip_next=
for arg in "$@"; do
    if [ -n "$skip_next" ]; then
        skip_next=
        continue
    fi
    case "$arg" in
    --emit=*) lint+=(--emit=metadata) ;;
    --out-dir) skip_next=1; lint+=(--out-dir "$scratch") ;;
    --out-dir=*) lint+=(--out-dir="$scratch") ;;
    --json=*) lint+=("$(printf '%s' "$arg" | sed -e 's/artifacts,\{0,1\}//; s/,$//')") ;;
    *) lint+=("$arg") ;;
    esac
done
"$clippy" "$rustc" "${lint[@]}" -D warnings
rm -rf "$scratch"
trap - EXIT
exec "$rustc" "$@"
