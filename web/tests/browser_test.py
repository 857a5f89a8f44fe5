"""The page in headless Chromium, against the native binary.

Serves web/www from a local static server, feeds the page the case-b pair and
the case-a checkpoint through its file pickers, saves the disparity through
its .npy download link and compares it with `mcstereo infer` on the portable
tier; then checks that a bad checkpoint and a pair of two sizes show the
library's message on the page, and that stop ends a run and the next one
works. Usage (what .ci/web runs):

    python web/tests/browser_test.py --chromium /usr/bin/chromium --mcstereo target/release/mcstereo

Exits non-zero, saying why, on any failure or missing piece.
"""

import argparse
import functools
import http.server
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from playwright.sync_api import sync_playwright

ROOT = Path(__file__).resolve().parents[2]
WWW = ROOT / "web" / "www"
PARITY = ROOT.parent / "shared" / "parity"
CASE_B_ITERS = 10  # as the case-b fixture was dumped
RUN_TIMEOUT_MS = 600_000


class Handler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {
        **http.server.SimpleHTTPRequestHandler.extensions_map,
        ".wasm": "application/wasm",
        ".js": "text/javascript",
    }

    def log_message(self, *args):
        pass


class IsolatedHandler(Handler):
    """Serves the page cross-origin isolated, as shared memory (threads) needs."""

    def end_headers(self):
        self.send_header("Cross-Origin-Opener-Policy", "same-origin")
        self.send_header("Cross-Origin-Embedder-Policy", "require-corp")
        super().end_headers()


def serve(isolated=False):
    handler = functools.partial(IsolatedHandler if isolated else Handler, directory=str(WWW))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}/"


def need(path: Path, what: str) -> Path:
    if not path.exists():
        sys.exit(f"browser_test: missing {what}: {path}")
    return path


def run_page(page, left, right, weights, iters, calib=None):
    """Sets the files, runs, and waits for either a result or an error."""
    page.set_input_files("#left", str(left))
    page.set_input_files("#right", str(right))
    page.set_input_files("#weights", [str(w) for w in weights])
    page.set_input_files("#calib", [str(calib)] if calib else [])
    page.fill("#iters", str(iters))
    page.evaluate("document.getElementById('error').textContent = ''")
    page.evaluate("document.getElementById('status').textContent = ''")
    started = time.monotonic()
    page.click("#run")
    page.wait_for_function(
        "document.getElementById('error').textContent !== '' || "
        "document.getElementById('status').textContent.startsWith('done')",
        timeout=RUN_TIMEOUT_MS,
    )
    return page.text_content("#error"), time.monotonic() - started


def native(mcstereo, left, right, weights, iters, out, extra=()):
    env = {**os.environ, "MCSTEREO_ISA": "portable"}
    cmd = [str(mcstereo), "infer", "--weights", str(weights), "--left", str(left),
           "--right", str(right), "--iters", str(iters), "--output", str(out), *extra]
    return subprocess.run(cmd, env=env, capture_output=True, text=True)


def download(page, link, path):
    with page.expect_download() as d:
        page.click(link)
    d.value.save_as(path)
    return path


def read_ply(path):
    """The vertices of a binary little-endian x, y, z float, r, g, b uchar PLY."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "u1", 3)])
    return data[:end], np.frombuffer(data[end:], dtype=vertex)


def compare(page, native_npy, tmp):
    """The page's .npy download against the native one."""
    got_path = download(page, "#npy", tmp / "page.npy")
    got, want = np.load(got_path), np.load(native_npy)
    if got.shape != want.shape or got.dtype != np.float32:
        sys.exit(f"browser_test: the page gave {got.dtype} {got.shape}, native {want.dtype} {want.shape}")
    diff = np.abs(got.astype(np.float64) - want)
    within = float(np.mean(diff <= 0.01))
    identical = bool(np.array_equal(got, want))
    print(f"case-b: max diff {diff.max():.3g} px, median {np.median(diff):.3g} px, "
          f"{100 * within:.2f} % within 0.01 px, bit-identical: {identical}")
    # tests/parity.rs's bound for case-b (F32_WITHIN_B): the arithmetic differs
    # from the native portable tier (see docs/web.md), so not bit for bit.
    if within < 0.995:
        sys.exit(f"browser_test: only {100 * within:.2f} % within 0.01 px (bound 99.5 %)")
    return got


# f = 100 px, principal point (80, 48), doffs 2 px, baseline 50 mm, for 160x96.
CALIB = "cam0=[100 0 80; 0 100 48; 0 0 1]\ncam1=[100 0 82; 0 100 48; 0 0 1]\ndoffs=2\nbaseline=50\nwidth=160\nheight=96\n"


def check_converted_and_cloud(page, args, tmp, left, right, weights, first):
    """A converted folder's two files give the .pth's disparity bit for bit; with
    a calibration, the page's PLY has the native `--ply`'s header and points."""
    folder = tmp / "converted"
    subprocess.run([args.mcstereo, "convert", str(weights), str(folder)], check=True, capture_output=True)
    calib = tmp / "calib.txt"
    calib.write_text(CALIB)
    files = [folder / "model.safetensors", folder / "config.json"]
    message, _ = run_page(page, left, right, files, CASE_B_ITERS, calib)
    if message:
        sys.exit(f"browser_test: the converted folder failed: {message}")
    again = np.load(download(page, "#npy", tmp / "converted.npy"))
    if not np.array_equal(again, first):
        sys.exit("browser_test: the converted folder gave another disparity than the .pth")
    header, got = read_ply(download(page, "#ply", tmp / "page.ply"))
    cli = native(args.mcstereo, left, right, weights, CASE_B_ITERS, tmp / "n.npy",
                 ["--calib", str(calib), "--ply", str(tmp / "native.ply")])
    if cli.returncode != 0:
        sys.exit(f"browser_test: the native --ply failed: {cli.stderr}")
    want_header, want = read_ply(tmp / "native.ply")
    if header != want_header or not np.array_equal(got["rgb"], want["rgb"]):
        sys.exit(f"browser_test: the PLY differs: {header!r} against {want_header!r}")
    worst = max(float(np.max(np.abs(got[k] - want[k]) / np.maximum(np.abs(want[k]), 1))) for k in "xyz")
    print(f"converted folder: bit-identical to the .pth; PLY of {len(got)} points, "
          f"worst relative coordinate difference {worst:.2g} against native")
    if worst > 1e-4:
        sys.exit("browser_test: the PLY's points are off")


def check_errors(page, mcstereo, tmp, left, right, other_size):
    bad = tmp / "bad.pth"
    bad.write_bytes(b"this is not a checkpoint\n" * 40)
    message, _ = run_page(page, left, right, [bad], 1)
    # The library's message, as the binary prints it for the same file.
    cli = native(mcstereo, left, right, "bad.pth", 1, tmp / "x.npy")
    subprocess_line = cli.stderr.strip().splitlines()[-1] if cli.stderr.strip() else ""
    print(f"bad checkpoint on the page: {message!r}")
    if not message or message not in subprocess_line:
        sys.exit(f"browser_test: the page said {message!r}; the binary said {subprocess_line!r}")
    weights = need(PARITY / "case-a" / "checkpoint.pth", "the case-a checkpoint")
    message, _ = run_page(page, left, other_size, [weights], 1)
    print(f"two sizes on the page: {message!r}")
    want = "the left image is 160x96 but the right one is 256x128: a stereo pair has one size"
    if message != want:
        sys.exit(f"browser_test: the page said {message!r}, not {want!r}")


def check_stop(page, left, right, weights):
    """Stop during a run ends it; the next run starts a new worker and finishes."""
    for field, path in [("#left", left), ("#right", right), ("#weights", weights)]:
        page.set_input_files(field, str(path))
    page.fill("#iters", str(CASE_B_ITERS))
    page.click("#run")
    page.wait_for_function("document.getElementById('progress').value >= 1", timeout=RUN_TIMEOUT_MS)
    page.click("#stop")
    if page.text_content("#status") != "stopped" or page.is_disabled("#run"):
        sys.exit(f"browser_test: stop left {page.text_content('#status')!r}")
    message, _ = run_page(page, left, right, [weights], 2)
    if message:
        sys.exit(f"browser_test: the run after a stop failed: {message}")
    print(f"after a stop: {page.text_content('#status')}")


def check_threads(browser, left, right, weights, one_thread, tmp):
    """Cross-origin isolated, the page runs the threaded build on several threads,
    within tests/parity.rs's case-b bound of the one-thread page."""
    need(WWW / "pkg-threads" / "mcstereo_web_bg.wasm", "the threaded build (web/build.sh threads)")
    server, url = serve(isolated=True)
    page = browser.new_page(accept_downloads=True)
    page.goto(url)
    message, _ = run_page(page, left, right, [weights], CASE_B_ITERS)
    status = page.text_content("#status")
    if message or " 1 thread(s)" in status:
        sys.exit(f"browser_test: isolated, the page said {message or status!r}")
    got = np.load(download(page, "#npy", tmp / "threads.npy"))
    within = float(np.mean(np.abs(got.astype(np.float64) - one_thread) <= 0.01))
    print(f"threads: {status}; {100 * within:.2f} % within 0.01 px of one thread, "
          f"bit-identical: {bool(np.array_equal(got, one_thread))}")
    if within < 0.995:
        sys.exit("browser_test: the threaded page is off")
    page.close()
    server.shutdown()


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--chromium", required=True)
    parser.add_argument("--mcstereo", required=True)
    parser.add_argument("--one-thread-only", action="store_true",
                        help="leave out the threaded page (.ci/run: its build needs nightly's std)")
    args = parser.parse_args()
    need(WWW / "pkg" / "mcstereo_web_bg.wasm", "the page's wasm (run web/build.sh)")
    case_b, case_a = PARITY / "case-b", PARITY / "case-a"
    left, right = need(case_b / "left.png", "case-b"), need(case_b / "right.png", "case-b")
    weights = need(case_a / "checkpoint.pth", "the case-a checkpoint")
    server, url = serve()
    with tempfile.TemporaryDirectory() as t, sync_playwright() as p:
        tmp = Path(t)
        os.chdir(tmp)  # the binary's error names bad.pth as the page does
        browser = p.chromium.launch(executable_path=args.chromium, headless=True)
        page = browser.new_page(accept_downloads=True)
        page.goto(url)
        if "Nothing leaves this machine" not in page.text_content("#local"):
            sys.exit("browser_test: the page does not say that nothing leaves the machine")
        message, seconds = run_page(page, left, right, [weights], CASE_B_ITERS)
        if message:
            sys.exit(f"browser_test: the page failed on case-b: {message}")
        print(f"case-b in the page: {seconds:.1f} s ({page.text_content('#status')})")
        out = tmp / "native.npy"
        cli = native(args.mcstereo, left, right, weights, CASE_B_ITERS, out)
        if cli.returncode != 0:
            sys.exit(f"browser_test: the native binary failed: {cli.stderr}")
        first = compare(page, out, tmp)
        check_converted_and_cloud(page, args, tmp, left, right, weights, first)
        check_errors(page, args.mcstereo, tmp, left, right, need(case_a / "right.png", "case-a"))
        check_stop(page, left, right, weights)
        if args.one_thread_only:
            print("threads: NOT TESTED in this run (--one-thread-only); .ci/web page tests them")
        else:
            check_threads(browser, left, right, weights, first, tmp)
        page.screenshot(path=str(ROOT / "target" / "web-page.png"), full_page=True)
        browser.close()
    server.shutdown()
    print("browser_test: ok")


if __name__ == "__main__":
    main()
