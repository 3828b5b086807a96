#!/usr/bin/env bash
# The browser and the server must make the same decisions from the same
# inputs. This builds `tandem` for wasm32 (WASI), runs it under Node on the
# example files, and compares its output with the native binary's byte for
# byte. `itvt --frames` prints every posterior with full f64 precision
# (shortest round-trip), so any difference in the last bit shows; `eval
# --json` does the same for whole simulated trials.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh
need_rust

if ! command -v node >/dev/null 2>&1; then
    apt_install nodejs
fi
if ! rustup target list --installed 2>/dev/null | grep -qx wasm32-wasip1 \
    && ! rustup target add wasm32-wasip1 >/dev/null 2>&1; then
    log "SKIPPED wasm determinism: rustup cannot provide wasm32-wasip1 on this machine"
    exit 0
fi

# Debug builds (the test command's): Rust neither contracts nor reorders
# floating-point operations at any optimisation level, and the shared
# crate's trigonometry is libm's (nalgebra's `libm-force`), so the bits do
# not depend on the profile. The native binary is the test build's when
# the test command gives it (TANDEM_NATIVE), else built here.
native=${TANDEM_NATIVE:-}
if [ -z "$native" ]; then
    log "cargo build (native)"
    cargo build -q --locked -p tandem-server --bin tandem
    native=target/debug/tandem
fi
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
# tandem-host-features lets this build reuse the native build's proc macros
# (its Cargo.toml says how); the log names any it compiled again.
log "cargo build (wasm32-wasip1)"
build_status=0
cargo build -q --locked -p tandem-server --bin tandem -p tandem-host-features --target wasm32-wasip1 \
    --message-format=json-diagnostic-rendered-ansi > "$out/build.json" || build_status=$?
python3 - "$out/build.json" <<'PY'
import json, sys
again = set()
for line in open(sys.argv[1]):
    message = json.loads(line)
    if message.get("reason") == "compiler-message":
        print(message["message"]["rendered"], end="", file=sys.stderr)
    elif message.get("reason") == "compiler-artifact" and not message["fresh"]:
        kind = message["target"]["kind"]
        if "/wasm32-wasip1/" not in message["filenames"][0] and kind != ["custom-build"]:
            again.add(message["target"]["name"])
if again:
    print("==> host crates compiled again for wasm32-wasip1 (features differ from the native build's; "
          "scripts/host-features/Cargo.toml): " + ", ".join(sorted(again)), file=sys.stderr)
PY
[ "$build_status" = 0 ] || die "the wasm32-wasip1 build failed"
wasm=target/wasm32-wasip1/debug/tandem.wasm
ex="$PWD/examples"

compare() {
    local name=$1; shift
    "$native" "$@" > "$out/$name.native"
    node --no-warnings scripts/wasi-run.mjs "$wasm" "$@" > "$out/$name.wasm"
    if ! cmp -s "$out/$name.native" "$out/$name.wasm"; then
        diff "$out/$name.native" "$out/$name.wasm" | head -n 20 >&2
        die "wasm and native differ on: tandem $*"
    fi
    log "identical: tandem $1 ... ($(wc -l < "$out/$name.native") lines)"
}

compare itvt-frames itvt --cell "$ex/cell.toml" --input "$ex/trial.csv" --frames
compare track-deep track --tree "$ex/deep_tree.json" --input "$ex/trial.csv"
compare track-vt track --tree "$ex/vt_tree.json" --input "$ex/trial.csv"
# The simulator too: whole trials of every system, every metric at full precision.
"$native" eval --system all --trials 2 --seed 5 --jobs 1 --json "$out/eval.native.json" > /dev/null
node --no-warnings scripts/wasi-run.mjs "$wasm" eval --system all --trials 2 --seed 5 --jobs 1 \
    --json "$out/eval.wasm.json" > /dev/null
if ! cmp -s "$out/eval.native.json" "$out/eval.wasm.json"; then
    diff "$out/eval.native.json" "$out/eval.wasm.json" | head -n 20 >&2
    die "wasm and native differ on: tandem eval --seed 5"
fi
log "identical: tandem eval ... ($(wc -c < "$out/eval.native.json") bytes of JSON)"
echo "wasm determinism: 4 passed, 0 failed"
