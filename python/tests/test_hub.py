"""`from_pretrained("owner/repo")` through a local stand-in for the HuggingFace
hub: a server on 127.0.0.1 that answers `/{repo}/resolve/main/{file}` as the hub
does (206 with Content-Range, ETag and X-Repo-Commit), HF_ENDPOINT at it and a
fresh HF_HOME. The wheel is built with the `hub` feature."""

import http.server
import threading
import zlib

import numpy as np
import pytest

from conftest import cli, crop

REPO_ID = "mcstereo-test/random-weights"
COMMIT = "0123456789abcdef0123456789abcdef01234567"


def serve(files):
    """A hub for `files` (name -> bytes) on a free port; returns the server."""

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            prefix = f"/{REPO_ID}/resolve/main/"
            body = files.get(self.path[len(prefix):]) if self.path.startswith(prefix) else None
            if body is None:
                self.send_response(404)
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            start, end = 0, len(body) - 1
            wanted = self.headers.get("Range", "")
            if wanted.startswith("bytes="):
                a, _, b = wanted[len("bytes="):].partition("-")
                start, end = int(a or 0), min(int(b) if b else end, end)
            self.send_response(206)
            self.send_header("Content-Length", str(end + 1 - start))
            self.send_header("Content-Range", f"bytes {start}-{end}/{len(body)}")
            self.send_header("ETag", f'"{zlib.crc32(body):08x}-{len(body)}"')
            self.send_header("X-Repo-Commit", COMMIT)
            self.end_headers()
            self.wfile.write(body[start:end + 1])

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


@pytest.fixture()
def converted(tmp_path, checkpoint):
    folder = tmp_path / "converted"
    cli("convert", checkpoint, folder)
    return {name: (folder / name).read_bytes() for name in ("config.json", "model.safetensors")}


def test_a_hub_id_downloads_then_loads_from_the_cache_offline(
    converted, model, tmp_path, monkeypatch
):
    import mcstereo

    server = serve(converted)
    monkeypatch.setenv("HF_ENDPOINT", f"http://127.0.0.1:{server.server_port}")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf-home"))
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    left, right = crop("case-b", "left"), crop("case-b", "right")
    expected = model.disparity(left, right, iters=2)
    try:
        downloaded = mcstereo.MCStereo.from_pretrained(REPO_ID)
    finally:
        server.shutdown()
    assert np.array_equal(downloaded.disparity(left, right, iters=2), expected)

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    cached = mcstereo.MCStereo.from_pretrained(REPO_ID)
    assert np.array_equal(cached.disparity(left, right, iters=2), expected)

    monkeypatch.setenv("HF_HOME", str(tmp_path / "empty-home"))
    with pytest.raises(mcstereo.Error, match="HF_HUB_OFFLINE=1"):
        mcstereo.MCStereo.from_pretrained(REPO_ID)
