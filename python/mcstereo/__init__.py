"""MC-Stereo stereo matching on the CPU: NumPy in, NumPy out, no torch.

>>> import mcstereo
>>> model = mcstereo.MCStereo.from_pretrained("sceneflow.pth")
>>> disparity = model.disparity(left, right, iters=32)   # float32 (H, W), pixels
"""

from ._mcstereo import (
    Calibration,
    Error,
    __version__,
    Inference,
    MCStereo,
    metrics,
    read_disparity,
    Rig,
    write_disparity,
)

__all__ = [
    "__version__",
    "Calibration",
    "Error",
    "Inference",
    "MCStereo",
    "metrics",
    "read_disparity",
    "Rig",
    "write_disparity",
]
