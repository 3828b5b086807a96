#!/usr/bin/env bash
# Builds the operator UI (web/, Leptos) into static/pkg/, where `tandem
# serve` serves it: cargo for wasm32, then wasm-bindgen at exactly the
# version in Cargo.lock (installed once into ~/.cache/tandem), then
# binaryen's wasm-opt (npm, pinned in web/npm), and last brotli and gzip, so
# that `tandem serve` sends the bundle compressed without compressing it.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/lib.sh

need_rust
ensure_wasm_target
bindgen=$(ensure_wasm_bindgen)
wasm_opt=$(ensure_web_tools)

log "building the UI (wasm32, profile web, via $WASM_TOOLCHAIN)"
wasm_cargo build --profile web -p tandem-web --locked
case "$WASM_TOOLCHAIN" in
    rustup) wasm=target/wasm32-unknown-unknown/web/tandem_web.wasm ;;
    debian) wasm=target/wasm-debian/wasm32-unknown-unknown/web/tandem_web.wasm ;;
esac
# The rest (wasm-bindgen, wasm-opt, brotli: about a minute) runs only when
# cargo's output changed since the bundle in static/pkg was made from it.
stamp=$(sha256sum "$wasm" | cut -c1-16)
if [ "$(cat static/pkg/.built-from 2>/dev/null)" = "$stamp" ]; then
    log "UI bundle unchanged (static/pkg)"
    exit 0
fi
rm -rf static/pkg
"$bindgen" --target web --no-typescript --out-dir static/pkg "$wasm"
bundle=static/pkg/tandem_web_bg.wasm
before=$(stat -c %s "$bundle")
# -O3 for speed, not -Oz: the live view's frame time matters more than the
# bytes, which brotli shrinks anyway. The features are those rustc's wasm32
# target enables, which wasm-bindgen's output keeps.
"$wasm_opt" -O3 --enable-bulk-memory --enable-mutable-globals --enable-nontrapping-float-to-int \
    --enable-sign-ext --enable-reference-types --enable-multivalue "$bundle" -o "$bundle.opt"
mv "$bundle.opt" "$bundle"
for file in static/pkg/*.wasm static/pkg/*.js; do
    brotli --best --force --keep "$file"
    gzip --best --force --keep "$file"
done
log "UI bundle: $(numfmt --to=iec "$before") from wasm-bindgen, $(numfmt --to=iec "$(stat -c %s "$bundle")") after wasm-opt," \
    "$(numfmt --to=iec "$(stat -c %s "$bundle.br")") with brotli, $(numfmt --to=iec "$(stat -c %s "$bundle.gz")") with gzip (static/pkg)"
echo "$stamp" > static/pkg/.built-from
