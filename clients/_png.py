"""A tiny PNG encoder and decoder (zlib + struct + numpy): the SDK must not depend on OpenCV.

``encode_png`` writes 8-bit grayscale, filter type 0 (None) on every row. ``decode_png`` reads 8-bit,
non-interlaced grayscale / gray+alpha / RGB / RGBA PNGs with any of the five row filters -- enough for our
own files, OpenCV's and the service's ``GET /v1/maps/{id}/image``; anything else raises ``ValueError``.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CHANNELS = {0: 1, 2: 3, 4: 2, 6: 4}  # PNG colour type -> channels


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(image: np.ndarray, *, level: int = 6) -> bytes:
    """PNG bytes of a 2-D ``uint8`` (gray) or ``bool`` (True = white = free) array."""
    arr = np.asarray(image)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"encode_png needs a non-empty 2-D array, got shape {arr.shape}")
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    elif arr.dtype != np.uint8:
        raise ValueError(f"encode_png needs a bool or uint8 array, got dtype {arr.dtype}")
    h, w = arr.shape
    raw = np.empty((h, w + 1), dtype=np.uint8)
    raw[:, 0] = 0  # filter type None on every row
    raw[:, 1:] = arr
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)  # 8-bit gray, deflate, no interlace
    return (_SIGNATURE + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(raw.tobytes(), level))
            + _chunk(b"IEND", b""))


def decode_png(data: bytes) -> np.ndarray:
    """The pixels of a PNG: ``(H, W)`` for gray, ``(H, W, C)`` otherwise, ``uint8``."""
    if not data.startswith(_SIGNATURE):
        raise ValueError("not a PNG file (bad signature)")
    pos, header, idat = len(_SIGNATURE), None, []
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if header is None:
        raise ValueError("PNG without an IHDR chunk")
    w, h, depth, ctype, _, _, interlace = header
    if depth != 8 or ctype not in _CHANNELS or interlace:
        raise ValueError(f"unsupported PNG: bit depth {depth}, colour type {ctype}, interlace {interlace} "
                         "(only 8-bit, non-interlaced gray/RGB(A) is read here)")
    bpp = _CHANNELS[ctype]
    stride = w * bpp
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8)
    if raw.size != h * (stride + 1):
        raise ValueError(f"PNG data has {raw.size} bytes, expected {h * (stride + 1)}")
    rows = raw.reshape(h, stride + 1)
    out = np.zeros((h + 1, stride), dtype=np.uint8)  # row 0: the zero row "above" the image
    for y in range(h):
        kind, line, prev = rows[y, 0], rows[y, 1:], out[y]
        if kind == 0:
            out[y + 1] = line
        elif kind == 2:  # Up
            out[y + 1] = line + prev
        elif kind == 1:  # Sub: a running sum per channel
            cur = line.reshape(w, bpp).astype(np.uint64).cumsum(axis=0) % 256
            out[y + 1] = cur.reshape(-1).astype(np.uint8)
        elif kind in (3, 4):  # Average, Paeth: sequential within the row
            out[y + 1] = _unfilter_seq(int(kind), line.tolist(), prev.tolist(), bpp)
        else:
            raise ValueError(f"PNG row {y} has unknown filter type {kind}")
    pixels = out[1:]
    return pixels.reshape(h, w) if bpp == 1 else pixels.reshape(h, w, bpp)


def _unfilter_seq(kind: int, line: list[int], prev: list[int], bpp: int) -> list[int]:
    cur = [0] * len(line)
    for i, x in enumerate(line):
        a = cur[i - bpp] if i >= bpp else 0
        b = prev[i]
        if kind == 3:
            cur[i] = (x + ((a + b) >> 1)) & 0xFF
            continue
        c = prev[i - bpp] if i >= bpp else 0
        p = a + b - c
        pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
        cur[i] = (x + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 0xFF
    return cur
