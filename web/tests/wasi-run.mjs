// Runs a wasm32-wasip1 test binary under Node's WASI (cargo's target runner
// for `cargo test --target wasm32-wasip1`, set by .ci/web), with the file
// system from / so that the tests find their fixtures, and its exit code.
import { readFile } from "node:fs/promises";
import { WASI } from "node:wasi";

const [wasm, ...args] = process.argv.slice(2);
const wasi = new WASI({
  version: "preview1",
  args: [wasm, ...args],
  env: process.env,
  preopens: { "/": "/" },
  returnOnExit: true,
});
const module = await WebAssembly.compile(await readFile(wasm));
const instance = await WebAssembly.instantiate(module, wasi.getImportObject());
process.exitCode = wasi.start(instance);
