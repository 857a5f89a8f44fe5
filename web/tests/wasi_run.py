"""Runs a wasm32-wasip1 test binary under wasmtime (the PyPI package), as
cargo's target runner for `cargo test --target wasm32-wasip1` (.ci/web sets
it): the file system from /, so that the tests find their fixtures, this
process's environment and standard streams, and the binary's exit code.

    python web/tests/wasi_run.py TEST.wasm [ARGS...]
"""

import os
import sys

import wasmtime


def main():
    wasm, *args = sys.argv[1:]
    config = wasmtime.WasiConfig()
    config.argv = [wasm, *args]
    config.env = list(os.environ.items())
    config.preopen_dir("/", "/")
    config.inherit_stdout()
    config.inherit_stderr()
    engine = wasmtime.Engine()
    store = wasmtime.Store(engine)
    store.set_wasi(config)
    linker = wasmtime.Linker(engine)
    linker.define_wasi()
    instance = linker.instantiate(store, wasmtime.Module.from_file(engine, wasm))
    try:
        instance.exports(store)["_start"](store)
    except wasmtime.ExitTrap as e:
        sys.exit(e.code)


if __name__ == "__main__":
    main()
