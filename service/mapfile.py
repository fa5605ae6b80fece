"""Map uploads: the format and the size from the file header, before anything is decoded.

A decompression bomb (a tiny PNG that inflates to gigapixels) is refused from its header; OpenCV's own
limit (``OPENCV_IO_MAX_IMAGE_PIXELS``, set by the service in every process) is the second guard.
"""

from __future__ import annotations

import re
import struct

from .errors import ApiError


def _bad(kind: str) -> ApiError:
    return ApiError(400, "invalid_map", f"the {kind} header is truncated or malformed", format=kind)


def _png(data: bytes) -> tuple[int, int]:
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise _bad("PNG")
    return struct.unpack(">II", data[16:24])


def _bmp(data: bytes) -> tuple[int, int]:
    if len(data) < 26:
        raise _bad("BMP")
    header_size = struct.unpack("<I", data[14:18])[0]
    if header_size == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sizes
        w, h = struct.unpack("<HH", data[18:22])
    else:
        w, h = struct.unpack("<ii", data[18:26])
    return abs(w), abs(h)  # a negative height means top-down rows


def _jpeg(data: bytes) -> tuple[int, int]:
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            raise _bad("JPEG")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        length = struct.unpack(">H", data[i + 2:i + 4])[0]
        # SOF0..SOF15 carry the frame size; C4 (DHT), C8 (JPG) and CC (DAC) are not frames
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + length
    raise _bad("JPEG")


_PNM_TOKEN = re.compile(rb"(?:\s|#[^\n]*\n?)*(\d+)")


def _pnm(data: bytes) -> tuple[int, int]:
    pos, out = 2, []
    for _ in range(2):
        m = _PNM_TOKEN.match(data, pos)
        if not m:
            raise _bad("PGM/PPM/PBM")
        out.append(int(m.group(1)))
        pos = m.end()
    return out[0], out[1]


def _movingai(data: bytes) -> tuple[int, int]:
    head = data[:4096].decode("ascii", errors="replace")
    h = re.search(r"^\s*height\s+(\d+)", head, re.M | re.I)
    w = re.search(r"^\s*width\s+(\d+)", head, re.M | re.I)
    if not (h and w):
        raise ApiError(400, "invalid_map", "Moving AI map: missing 'height'/'width' header lines",
                       format="movingai")
    return int(w.group(1)), int(h.group(1))


def sniff(data: bytes) -> tuple[str, int, int]:
    """(format, width, height) of a map file; ApiError 400 for an empty or malformed header, 415 otherwise."""
    if not data:
        raise ApiError(400, "invalid_map", "the map file is empty (0 bytes)", size=0)
    if data.startswith(b"\x89PNG\r\n\x1a\n"):
        return ("png", *_png(data))
    if data.startswith(b"\xff\xd8"):
        return ("jpeg", *_jpeg(data))
    if data.startswith(b"BM"):
        return ("bmp", *_bmp(data))
    if len(data) > 2 and data[0:1] == b"P" and data[1:2] in b"123456" and data[2:3].isspace():
        return ("pnm", *_pnm(data))
    if data.lstrip()[:5].lower() == b"type ":
        return ("movingai", *_movingai(data))
    raise ApiError(415, "unsupported_media_type",
                   f"the map file (starting {data[:8]!r}) is not a PNG, JPEG, BMP, PGM image or a Moving AI "
                   f".map file", supported=["png", "jpeg", "bmp", "pgm", "movingai"])


def check(data: bytes, *, max_bytes: int, max_pixels: int) -> tuple[str, int, int]:
    """Sniff and enforce the byte and pixel limits (413 payload_too_large)."""
    if len(data) > max_bytes:
        raise ApiError(413, "payload_too_large", f"the map file has {len(data)} bytes, more than the limit "
                       f"max_upload_bytes={max_bytes}", size=len(data), limit=max_bytes)
    kind, w, h = sniff(data)
    if w * h > max_pixels:
        raise ApiError(413, "payload_too_large", f"the map is {w}x{h} = {w * h} pixels, more than the limit "
                       f"max_map_pixels={max_pixels}", width=w, height=h, limit=max_pixels)
    if w == 0 or h == 0:
        raise ApiError(400, "invalid_map", f"the map is {w}x{h}: empty", width=w, height=h)
    return kind, w, h
