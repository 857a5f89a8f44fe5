"""The README's browser numbers: the page in headless Chromium on the case-a
pair (128x256) at 32 iterations, served plainly (one thread) and cross-origin
isolated (the threaded build, a thread per core), against `mcstereo bench`
on one thread on the same machine. Prints the model's time in the worker for each run (the
first one loads the checkpoint before it; the time covers the run alone),
the WebAssembly memory after the runs (it only grows: the peak) and the
Chromium processes' peak resident memory as Linux counts it.

    python web/tests/browser_bench.py --chromium /usr/bin/chromium --mcstereo target/release/mcstereo
"""

import argparse
import json
import os
import re
import subprocess

from playwright.sync_api import sync_playwright

from browser_test import PARITY, need, run_page, serve

RUNS = 3


def chromium_peak_kib():
    """Peak RSS (VmHWM) of each Chromium process, the largest (the worker's renderer)."""
    peaks = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if b"chrom" not in f.read().split(b"\0")[0]:
                    continue
            with open(f"/proc/{pid}/status") as f:
                peaks += [int(m) for m in re.findall(r"VmHWM:\s+(\d+) kB", f.read())]
        except OSError:
            continue
    return max(peaks, default=0)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--chromium", required=True)
    parser.add_argument("--mcstereo", required=True)
    args = parser.parse_args()
    case = PARITY / "case-a"
    left, right = need(case / "left.png", "case-a"), need(case / "right.png", "case-a")
    weights = need(case / "checkpoint.pth", "the case-a checkpoint")
    for isolated in [False, True]:
        server, url = serve(isolated)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=args.chromium, headless=True)
            page = browser.new_page()
            page.goto(url)
            for run in range(RUNS):
                message, _ = run_page(page, left, right, [weights], 32)
                if message:
                    raise SystemExit(f"browser_bench: {message}")
                print(f"page run {run + 1}, isolated {isolated}: {page.text_content('#status')}")
            print(f"largest Chromium process peak RSS: {chromium_peak_kib() / 1024:.0f} MiB")
            browser.close()
        server.shutdown()
    for isa in ["portable", ""]:
        env = {**os.environ, "MCSTEREO_ISA": isa}
        cmd = [args.mcstereo, "bench", "--weights", str(weights), "--height", "128",
               "--width", "256", "--iters", "32", "--threads", "1", "--repeats", str(RUNS), "--json"]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
        print(f"native, MCSTEREO_ISA={isa or '(best)'}: {json.dumps(json.loads(out))}")


if __name__ == "__main__":
    main()
