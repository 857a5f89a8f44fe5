"""Fixtures of the Python tests: the parity checkpoint and crops in ../shared,
and the `mcstereo` binary the outputs are compared against.

Run against the installed wheel, never the source tree (see README, "Python").
A missing fixture or binary fails the test that needs it; nothing is skipped.
"""

import os
import pathlib
import subprocess

import numpy as np
import pytest
from PIL import Image

REPO = pathlib.Path(__file__).resolve().parents[2]
PARITY = pathlib.Path(os.environ.get("MCSTEREO_PARITY_DIR", REPO.parent / "shared" / "parity"))
DATA = pathlib.Path(os.environ.get("MCSTEREO_DATA_DIR", REPO.parent / "shared" / "data"))
BINARY = pathlib.Path(os.environ.get("MCSTEREO_BIN", REPO / "target" / "release" / "mcstereo"))


def fixture_path(root, relative):
    path = pathlib.Path(root) / relative
    if not path.exists():
        pytest.fail(f"fixture {path} is missing: set MCSTEREO_PARITY_DIR / MCSTEREO_DATA_DIR")
    return path


@pytest.fixture(scope="session")
def checkpoint():
    return fixture_path(PARITY, "case-a/checkpoint.pth")


@pytest.fixture(scope="session")
def model(checkpoint):
    import mcstereo

    return mcstereo.MCStereo.from_pretrained(checkpoint)


def crop(case, side):
    """A parity crop as a uint8 (H, W, 3) array."""
    return np.asarray(Image.open(fixture_path(PARITY, f"{case}/{side}.png")).convert("RGB"))


def dumped(case, name):
    return np.load(fixture_path(PARITY, f"{case}/{name}.npy"))


def cli(*args):
    """Runs the mcstereo binary; fails the test with its stderr if it fails."""
    if not BINARY.exists():
        pytest.fail(f"the mcstereo binary {BINARY} is missing: build it or set MCSTEREO_BIN")
    done = subprocess.run([str(BINARY), *map(str, args)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.fail(f"mcstereo {' '.join(map(str, args))} failed: {done.stderr}")
    return done
