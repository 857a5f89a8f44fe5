#!/usr/bin/env python3
"""Writes the seed corpus of every fuzz target into CORPUS/<target>/.

Seeds are small files in each real format, made from the fixtures in ../shared
(the case-a checkpoint's pickle, the Middlebury ground truth, the case-b
image and arrays) and from the committed seeds/ folder. Only the standard
library: the fuzz run must not need numpy, PIL or torch.
"""

import ast
import collections
import io
import json
import pickle
import struct
import sys
import types
import zipfile
import zlib
from pathlib import Path

HERE = Path(__file__).resolve().parent
SHARED = HERE.parent.parent / "shared"


def write(corpus, target, name, data):
    folder = corpus / target
    folder.mkdir(parents=True, exist_ok=True)
    (folder / name).write_bytes(data)


# --- PyTorch checkpoints without torch -------------------------------------


def fake_torch():
    """Modules named like torch's, so pickle writes the globals torch writes."""
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(*args):
        raise NotImplementedError

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    storages = {}
    for name in ("FloatStorage", "LongStorage", "HalfStorage", "DoubleStorage"):
        cls = type(name, (), {"__module__": "torch"})
        setattr(torch, name, cls)
        storages[name] = cls
    torch._utils = utils
    sys.modules["torch"] = torch
    sys.modules["torch._utils"] = utils
    return _rebuild_tensor_v2, storages


REBUILD, STORAGES = fake_torch()


class Storage:
    def __init__(self, kind, key, numel):
        self.kind, self.key, self.numel = kind, key, numel


class Tensor:
    def __init__(self, storage, offset, shape, stride):
        self.args = (storage, offset, tuple(shape), tuple(stride), False, collections.OrderedDict())

    def __reduce__(self):
        return (REBUILD, self.args)


class TorchPickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, Storage):
            return ("storage", STORAGES[obj.kind], obj.key, "cpu", obj.numel)
        return None


def state_dict_pickle(tensors):
    out = io.BytesIO()
    TorchPickler(out, protocol=2).dump(collections.OrderedDict(tensors))
    return out.getvalue()


def small_state_dict():
    """Three tensors over two storages, as `torch.save(model.state_dict())` lays them."""
    s0 = Storage("FloatStorage", "0", 24)
    s1 = Storage("LongStorage", "1", 4)
    return [
        ("module.fnet.conv1.weight", Tensor(s0, 0, [2, 3, 2, 2], [12, 4, 2, 1])),
        ("module.fnet.conv1.bias", Tensor(s0, 8, [2], [1])),
        ("module.update.count", Tensor(s1, 0, [4], [1])),
    ]


def pth_zip(pickle_bytes, storages):
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as z:
        z.writestr("archive/data.pkl", pickle_bytes)
        z.writestr("archive/byteorder", "little")
        for key, data in storages.items():
            z.writestr(f"archive/data/{key}", data)
        z.writestr("archive/version", "3\n")
    return out.getvalue()


def checkpoint_seeds(corpus):
    sd = small_state_dict()
    pkl = state_dict_pickle(sd)
    nested = state_dict_pickle([("state_dict", collections.OrderedDict(sd)), ("epoch", 3)])
    floats = struct.pack("<24f", *[i / 8 for i in range(24)])
    longs = struct.pack("<4q", 1, 2, 3, 4)
    write(corpus, "pth", "small.pth", pth_zip(pkl, {"0": floats, "1": longs}))
    write(corpus, "pth", "nested.pth", pth_zip(nested, {"0": floats, "1": longs}))
    write(corpus, "pth_pickle", "small.pkl", pkl)
    write(corpus, "pth_pickle", "nested.pkl", nested)
    real = SHARED / "parity/case-a/checkpoint.pth"
    with zipfile.ZipFile(real) as z:
        name = next(n for n in z.namelist() if n.endswith("/data.pkl"))
        real_pkl = z.read(name)
    write(corpus, "pth_pickle", "case-a.pkl", real_pkl)
    # The real pickle with its first storage entries cut to 64 bytes each.
    with zipfile.ZipFile(real) as z:
        prefix = name[: -len("data.pkl")]
        first = {f"{k}": z.read(f"{prefix}data/{k}")[:64] for k in range(4)}
    write(corpus, "pth", "case-a-cut.pth", pth_zip(real_pkl, first))


# --- safetensors + config.json ---------------------------------------------


def safetensors(tensors):
    header, data = {}, b""
    for name, (dtype, shape, raw) in tensors.items():
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + data


def pretrained_seeds(corpus):
    config = (HERE / "seeds/config.json").read_bytes()
    compact = json.dumps(json.loads(config), separators=(",", ":")).encode()
    weights = safetensors(
        {
            "fnet.conv1.weight": ("F32", [2, 3], struct.pack("<6f", *range(6))),
            "fnet.conv1.bias": ("F64", [2], struct.pack("<2d", 0.5, -1)),
        }
    )
    write(corpus, "pretrained_folder", "small", compact + b"\0" + weights)
    write(corpus, "pretrained_folder", "config-only", config)


# --- images and disparity files --------------------------------------------


def png(width, height, bit_depth, color_type, rows):
    """A PNG of `rows` (bytes per row, unfiltered), written by hand."""

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, color_type, 0, 0, 0)
    raw = b"".join(b"\0" + r for r in rows)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def read_pfm(path):
    data = path.read_bytes()
    parts = data.split(b"\n", 3)
    width, height = map(int, parts[1].split())
    scale = float(parts[2])
    little = scale < 0
    count = width * height
    values = struct.unpack(("<" if little else ">") + f"{count}f", parts[3][: 4 * count])
    return width, height, values  # rows bottom to top, as stored


def crop(width, values, x0, y0, w, h):
    return [values[(y0 + y) * width + x0 + x] for y in range(h) for x in range(w)]


def pfm(w, h, values):
    return f"Pf\n{w} {h}\n-1.0\n".encode() + struct.pack(f"<{w * h}f", *values)


def npy(descr, shape, raw, fortran=False):
    header = f"{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {tuple(shape)}, }}"
    header += " " * (-(len(header) + 11) % 64) + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode() + raw


def read_npy(path):
    data = path.read_bytes()
    (length,) = struct.unpack("<H", data[8:10])
    header = ast.literal_eval(data[10 : 10 + length].decode())
    return header, data[10 + length :]


def disparity_seeds(corpus):
    gt = SHARED / "data/middlebury/Motorcycle/disp0GT.pfm"
    width, height, values = read_pfm(gt)
    w, h = 16, 12
    part = crop(width, values, width // 2, height // 2, w, h)
    write(corpus, "pfm", "motorcycle-16x12.pfm", pfm(w, h, part))
    big_endian = f"Pf\n{w} {h}\n1.0\n".encode() + struct.pack(f">{w * h}f", *part)
    write(corpus, "pfm", "big-endian.pfm", big_endian)
    color = f"PF\n4 2\n-1.0\n".encode() + struct.pack("<24f", *part[:24])
    write(corpus, "pfm", "color.pfm", color)

    finite = [v if v == v and v != float("inf") else 0.0 for v in part]
    rows = [
        b"".join(struct.pack(">H", min(65535, int(v * 256))) for v in finite[y * w : (y + 1) * w])
        for y in range(h)
    ]
    write(corpus, "kitti_png", "motorcycle-16x12.png", png(w, h, 16, 0, rows))

    header, raw = read_npy(SHARED / "parity/case-a/disparity.npy")
    write(corpus, "npy", "disparity-8x8.npy", npy(header["descr"], [8, 8], raw[: 64 * 4]))
    write(corpus, "npy", "fortran-4x4.npy", npy(header["descr"], [4, 4], raw[: 16 * 4], True))
    header, raw = read_npy(SHARED / "parity/case-a/init_topk_index.npy")
    write(corpus, "npy", "int64-2x3x4.npy", npy(header["descr"], [2, 3, 4], raw[: 24 * 8]))

    write(corpus, "image", "case-b-left.png", (SHARED / "parity/case-b/left.png").read_bytes())
    rgb = [bytes(c for x in range(w) for c in (x * 16, y * 20, (x + y) * 8)) for y in range(h)]
    write(corpus, "image", "rgb8.png", png(w, h, 8, 2, rgb))
    gray16 = [b"".join(struct.pack(">H", x * 4000 + y) for x in range(w)) for y in range(h)]
    write(corpus, "image", "gray16.png", png(w, h, 16, 0, gray16))
    ppm = f"P6\n{w} {h}\n255\n".encode() + b"".join(rgb)
    write(corpus, "image", "rgb8.ppm", ppm)


def copy_committed(corpus):
    """seeds/<target>/* as they are (formats written by other tools: JPEG, TIFF, BMP, text)."""
    for folder in (HERE / "seeds").iterdir():
        if folder.is_dir():
            for f in folder.iterdir():
                write(corpus, folder.name, f.name, f.read_bytes())


def main():
    corpus = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE / "corpus"
    checkpoint_seeds(corpus)
    pretrained_seeds(corpus)
    disparity_seeds(corpus)
    copy_committed(corpus)


if __name__ == "__main__":
    main()
