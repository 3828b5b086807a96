// Runs a wasm32-wasip1 build of `tandem` under Node's WASI, with the host's
// file system visible at the same paths. Used by wasm-determinism.sh.
//
//   node --no-warnings scripts/wasi-run.mjs tandem.wasm itvt --cell /abs/cell.toml ...
import { readFile } from "node:fs/promises";
import { WASI } from "node:wasi";
import process from "node:process";

const [wasmPath, ...args] = process.argv.slice(2);
const wasi = new WASI({
  version: "preview1",
  args: ["tandem", ...args],
  env: {},
  preopens: { "/": "/" },
  returnOnExit: true,
});
const module = await WebAssembly.compile(await readFile(wasmPath));
const instance = await WebAssembly.instantiate(module, wasi.getImportObject());
process.exitCode = wasi.start(instance);
