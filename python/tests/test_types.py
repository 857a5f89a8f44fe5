"""The stubs against the README: mypy, with the installed package, accepts the
README's Python example as written, and rejects images given as paths."""

import re
import subprocess
import sys

import pytest

from conftest import REPO

# open3d ships no types; the example's calls into it are not what is checked.
MYPY_CONFIG = "[mypy]\nwarn_unused_ignores = True\n\n[mypy-open3d.*]\nignore_missing_imports = True\n"


def readme_example():
    text = (REPO / "README.md").read_text()
    section = text[text.index("\n## Python\n"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def mypy(tmp_path, source):
    (tmp_path / "mypy.ini").write_text(MYPY_CONFIG)
    (tmp_path / "example.py").write_text(source)
    return subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", "mypy.ini", "--no-incremental",
         "example.py"],
        cwd=tmp_path, capture_output=True, text=True,
    )


def test_mypy_accepts_the_readme_example(tmp_path):
    example = readme_example()
    assert "mcstereo.MCStereo.from_pretrained" in example
    done = mypy(tmp_path, example)
    assert done.returncode == 0, done.stdout + done.stderr


@pytest.mark.parametrize("call", [
    'model.disparity("im0.png", right)',
    "model.disparity(None, right)",
    'mcstereo.metrics(disp, gt)["valid_pixels"] + ""',
    "calib.point_cloud(disp, left, max_depth='far')",
])
def test_mypy_rejects_what_the_code_refuses(tmp_path, call):
    source = (
        "import numpy as np\nimport mcstereo\n"
        "model = mcstereo.MCStereo.from_pretrained('m.pth')\n"
        "left = right = np.zeros((4, 4, 3), np.uint8)\n"
        "disp = gt = np.zeros((4, 4), np.float32)\n"
        "calib = mcstereo.Calibration(focal=1.0, baseline=1.0, cx=0.0, cy=0.0)\n"
        f"{call}\n"
    )
    done = mypy(tmp_path, source)
    assert done.returncode == 1 and "example.py:7: error" in done.stdout, done.stdout
