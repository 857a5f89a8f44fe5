"""Type stubs of mcstereo: MC-Stereo stereo matching, NumPy in and out."""

from os import PathLike
from typing import Any, BinaryIO, Callable, Dict, Literal, Optional, Protocol, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str

class _SupportsArray(Protocol):
    """What numpy.asarray reads through __array__ (NumPy arrays, torch tensors)."""

    def __array__(self) -> npt.NDArray[Any]: ...

class _ArrayInterface(Protocol):
    """What numpy.asarray reads through __array_interface__ (PIL images)."""

    @property
    def __array_interface__(self) -> Dict[str, Any]: ...

_Path = Union[str, PathLike[str]]
# A file by its path, or its contents: bytes, or a binary file object.
_File = Union[_Path, bytes, bytearray, BinaryIO]
_Level = Union[int, float]
# Not npt.ArrayLike, which takes str: a path or None is a TypeError at run time.
_Image = Union[
    _SupportsArray, _ArrayInterface, Sequence[Sequence[Union[_Level, Sequence[_Level]]]]
]
_Map = Union[_SupportsArray, Sequence[Sequence[float]]]
_Mask = Union[_SupportsArray, Sequence[Sequence[bool]]]
_Channels = Literal["rgb", "bgr"]
_Callback = Callable[[int, int], object]

# What metrics() returns: the counts are ints, the metrics floats (NaN when
# no pixel is scored).
_Metrics = TypedDict(
    "_Metrics",
    {
        "valid_pixels": int,
        "non_finite_predictions": int,
        "epe": float,
        "bad1": float,
        "bad2": float,
        "bad3": float,
        "bad4": float,
        "d1_all": float,
    },
)

class Error(RuntimeError):
    """A checkpoint, image or file mcstereo cannot use; the message names it."""

class Inference:
    """What MCStereo.infer returns."""

    @property
    def disparity(self) -> npt.NDArray[np.float32]: ...
    @property
    def confidence(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def valid(self) -> Optional[npt.NDArray[np.bool_]]: ...

class MCStereo:
    """The stereo network: load it once, then call disparity or infer."""

    @staticmethod
    def from_pretrained(
        source: _File,
        threads: Optional[int] = None,
        precision: Optional[str] = None,  # "f64", "f32", "mixed" or "split:LAYER,..."
        *,
        allow_nonfinite: bool = False,
    ) -> MCStereo: ...
    def disparity(
        self,
        left: _Image,
        right: _Image,
        iters: int = 32,
        *,
        channels: _Channels = "rgb",
        callback: Optional[_Callback] = None,
    ) -> npt.NDArray[np.float32]: ...
    def infer(
        self,
        left: _Image,
        right: _Image,
        iters: int = 32,
        *,
        confidence: bool = False,
        lr_check: Optional[float] = None,
        channels: _Channels = "rgb",
        callback: Optional[_Callback] = None,
        rig: Optional[Rig] = None,
    ) -> Inference: ...
    @property
    def threads(self) -> int: ...
    @property
    def precision(self) -> str: ...
    @property
    def isa(self) -> str: ...

class Calibration:
    """Rectified pinhole intrinsics and baseline: disparity to depth and points."""

    def __init__(
        self, focal: float, baseline: float, cx: float, cy: float, doffs: float = 0.0
    ) -> None: ...
    @staticmethod
    def from_file(path: _File, *, rescale: bool = False) -> Calibration: ...
    def depth(self, disparity: _Map) -> npt.NDArray[np.float32]: ...
    def point_cloud(
        self,
        disparity: _Map,
        image: _Image,
        max_depth: Optional[float] = None,
        *,
        channels: _Channels = "rgb",
    ) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]: ...
    @property
    def focal(self) -> float: ...
    @property
    def baseline(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...
    @property
    def doffs(self) -> float: ...

class Rig:
    """A raw stereo rig's calibration: rectifies pairs as OpenCV does."""

    @staticmethod
    def from_file(
        path: _File,
        right: Optional[_File] = None,
        *,
        alpha: Optional[float] = None,
        rescale: bool = False,
    ) -> Rig: ...
    def rectify(
        self, left: _Image, right: _Image, *, channels: _Channels = "rgb"
    ) -> Tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]: ...
    @property
    def calibration(self) -> Calibration: ...

def read_disparity(path: _File) -> npt.NDArray[np.float32]: ...
def write_disparity(path: _Path, disparity: _Map) -> None: ...
def metrics(disparity: _Map, gt: _Map, valid: Optional[_Mask] = None) -> _Metrics: ...
