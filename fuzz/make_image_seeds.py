#!/usr/bin/env python3
"""Writes seeds/image/kind-*: one small image of each feature class the image
readers branch on, so that the fuzzer starts inside each branch instead of
having to find it: tiled, planar, BigTIFF, palette, 16-bit, CMYK and turned
TIFFs; palette, 16-bit and ICC PNGs; progressive, CMYK and EXIF JPEGs; every
BMP header (core, info, v4, v5) and RLE8. Needs PIL and numpy, once, to
write the seeds; the fuzz run itself reads only the committed files.

    python3 fuzz/make_image_seeds.py
"""

import io
import struct
import zlib
from pathlib import Path

import numpy as np
from PIL import Image

OUT = Path(__file__).resolve().parent / "seeds" / "image"
W, H = 24, 16


def rgb():
    y, x = np.mgrid[0:H, 0:W]
    return np.dstack([x * 10, y * 15, (x + y) * 6]).astype(np.uint8)


def pil_bytes(image, fmt, **options):
    out = io.BytesIO()
    image.save(out, fmt, **options)
    return out.getvalue()


def tiff(samples, *, tile=None, planar=1, big=False):
    """An uncompressed TIFF of `samples` (H, W, C uint8), in strips or in
    `tile`-sided tiles, colour planes together (1) or separate (2)."""
    channels = samples.shape[2]
    planes = [samples[..., c : c + 1] for c in range(channels)] if planar == 2 else [samples]
    if tile is None:
        chunks = [plane.tobytes() for plane in planes]
    else:
        chunks = []
        for plane in planes:
            for y0 in range(0, H, tile):
                for x0 in range(0, W, tile):
                    block = np.zeros((tile, tile, plane.shape[2]), np.uint8)
                    part = plane[y0 : y0 + tile, x0 : x0 + tile]
                    block[: part.shape[0], : part.shape[1]] = part
                    chunks.append(block.tobytes())
    word, head = (8, 16) if big else (4, 8)
    offsets, at = [], head
    for chunk in chunks:
        offsets.append(at)
        at += len(chunk)
    entries = {256: [W], 257: [H], 258: [8] * channels, 259: [1], 262: [2 if channels >= 3 else 1],
               277: [channels], 284: [planar]}
    if tile:
        entries.update({322: [tile], 323: [tile], 324: offsets, 325: [len(c) for c in chunks]})
    else:
        entries.update({273: offsets, 278: [H], 279: [len(c) for c in chunks]})
    pack = "<Q" if big else "<I"
    extra, fields = b"", []
    for tag in sorted(entries):
        values = entries[tag]
        kind, data = 4, b"".join(struct.pack("<I", v) for v in values)
        if len(data) > word:
            offset = at + len(extra)
            extra += data
            data = struct.pack(pack, offset)
        fields.append((tag, kind, len(values), data.ljust(word, b"\0")))
    ifd = at + len(extra)
    out = b"II" + (struct.pack("<HHHQ", 43, 8, 0, ifd) if big else struct.pack("<HI", 42, ifd))
    out += b"".join(chunks) + extra
    out += struct.pack("<Q" if big else "<H", len(fields))
    for tag, kind, count, data in fields:
        out += struct.pack("<HH", tag, kind) + struct.pack(pack, count) + data
    return out + struct.pack(pack, 0)


def bmp(header_size, *, rle8=False):
    """A BMP with a DIB header of `header_size` bytes (12: OS/2 core, 40:
    info, 108: v4, 124: v5), 24-bit, or 8-bit RLE with a gray palette."""
    if rle8:
        rows = b"".join(bytes([W, y * 15]) for y in range(H)) + b"\0\1"
        pixels, bits, palette = rows, 8, b"".join(bytes([g, g, g, 0]) for g in range(256))
    else:
        rows = [rgb()[y, :, ::-1].tobytes().ljust((W * 3 + 3) // 4 * 4, b"\0") for y in reversed(range(H))]
        pixels, bits, palette = b"".join(rows), 24, b""
    if header_size == 12:
        dib = struct.pack("<IHHHH", 12, W, H, 1, bits)
    else:
        dib = struct.pack("<IiiHHIIiiII", header_size, W, H, 1, bits, 1 if rle8 else 0,
                          len(pixels), 2835, 2835, 256 if rle8 else 0, 0)
        dib = dib.ljust(header_size, b"\0")
    start = 14 + len(dib) + len(palette)
    return b"BM" + struct.pack("<IHHI", start + len(pixels), 0, 0, start) + dib + palette + pixels


def png_with_corrupt_icc():
    plain = pil_bytes(Image.fromarray(rgb()), "PNG")
    data = b"broken\0\0" + b"\x78\x9c\xff\xff\x13\x37"
    chunk = struct.pack(">I", len(data)) + b"iCCP" + data
    chunk += struct.pack(">I", zlib.crc32(b"iCCP" + data))
    return plain[:33] + chunk + plain[33:]


def seeds():
    image = Image.fromarray(rgb())
    exif = Image.Exif()
    exif[274] = 6
    yield "tiled.tif", tiff(rgb(), tile=16)
    yield "tiled-planar.tif", tiff(rgb(), tile=16, planar=2)
    yield "strips-planar.tif", tiff(rgb(), planar=2)
    yield "bigtiff.tif", tiff(rgb(), big=True)
    yield "palette.tif", pil_bytes(image.quantize(16), "TIFF")
    yield "gray16.tif", pil_bytes(Image.fromarray(rgb()[..., 0].astype(np.uint16) * 257), "TIFF")
    yield "cmyk.tif", pil_bytes(image.convert("CMYK"), "TIFF", compression="tiff_lzw")
    yield "turned.tif", pil_bytes(image, "TIFF", tiffinfo={274: 6})
    yield "palette.png", pil_bytes(image.quantize(16), "PNG")
    yield "gray16.png", pil_bytes(Image.fromarray(rgb()[..., 1].astype(np.uint16) * 257), "PNG")
    yield "icc-corrupt.png", png_with_corrupt_icc()
    yield "progressive.jpg", pil_bytes(image, "JPEG", progressive=True)
    yield "cmyk.jpg", pil_bytes(image.convert("CMYK"), "JPEG")
    yield "turned.jpg", pil_bytes(image, "JPEG", exif=exif)
    for size, name in [(12, "core"), (40, "info"), (108, "v4"), (124, "v5")]:
        yield f"{name}.bmp", bmp(size)
    yield "rle8.bmp", bmp(40, rle8=True)


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    for name, data in seeds():
        (OUT / f"kind-{name}").write_bytes(data)
        print(f"{OUT / ('kind-' + name)}: {len(data)} bytes")


if __name__ == "__main__":
    main()
