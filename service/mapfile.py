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


#: Markers read before a JPEG's frame header (real files have a few dozen: APPn, DQT, DHT, ...); a scan of
#: every marker of a 32 MiB file (fill bytes or 2-byte segments) would hold the event loop for seconds.
_JPEG_MAX_MARKERS = 1024


def _jpeg(data: bytes) -> tuple[int, int]:
    i = 2
    for _ in range(_JPEG_MAX_MARKERS):
        if i + 9 >= len(data):
            break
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


#: Whitespace and comments, then a number of at most 12 digits. Unambiguous (a comment runs to its line's
#: end), so a failed match does not backtrack exponentially (``P5 ####...x`` took minutes with
#: ``#[^\n]*\n?``); read from the first _PNM_HEAD bytes only.
_PNM_TOKEN = re.compile(rb"(?:\s|#[^\n]*(?:\n|\Z))*(\d{1,12})(?!\d)")
_PNM_HEAD = 64 << 10


def _pnm(data: bytes) -> tuple[int, int]:
    head = data[:_PNM_HEAD]
    pos, out = 2, []
    for _ in range(2):
        m = _PNM_TOKEN.match(head, pos)
        if not m:
            raise _bad("PGM/PPM/PBM")
        out.append(int(m.group(1)))
        pos = m.end()
    return out[0], out[1]


def _movingai(data: bytes) -> tuple[int, int]:
    from planner import InvalidMapError
    from planner.grid import movingai_header  # the loader's own parser: the size checked is the size loaded

    try:
        height, width, _ = movingai_header(data)
    except InvalidMapError as exc:
        raise ApiError(400, "invalid_map", exc.message, format="movingai", **exc.details) from None
    return width, height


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


def check(data: bytes, *, max_bytes: int, max_pixels: int, part: str = "file") -> tuple[str, int, int]:
    """Sniff and enforce the byte and pixel limits (413 payload_too_large); ``part`` names the upload part."""
    check_size(data, max_bytes=max_bytes, part=part)
    kind, w, h = sniff(data)
    _check_pixels(w, h, max_pixels, part)
    if w == 0 or h == 0:
        raise ApiError(400, "invalid_map", f"the map is {w}x{h}: empty", field=part, width=w, height=h)
    return kind, w, h


def check_size(data: bytes, *, max_bytes: int, part: str = "file") -> None:
    if len(data) > max_bytes:
        raise ApiError(413, "payload_too_large", f"the map file (part {part!r}) has {len(data)} bytes, more than "
                       f"the limit max_upload_bytes={max_bytes}", field=part, size=len(data), limit=max_bytes)


def check_head(head: bytes, *, max_pixels: int, part: str = "file", member: str | None = None) -> None:
    """The pixel limit from the first bytes of an image that is still being inflated (from a zip): a bomb is
    refused before the rest is unpacked. A header that needs more bytes is left to :func:`check`."""
    try:
        _, w, h = sniff(head)
    except ApiError as exc:
        if exc.status == 400:  # truncated here; the whole image is checked once it is read
            return
        raise
    _check_pixels(w, h, max_pixels, part, member)


def check_yaml(data: bytes, *, part: str = "yaml") -> None:
    """A ROS map YAML part: at most MAX_YAML_BYTES (a map_server YAML is a few hundred bytes), refused unparsed."""
    from planner.rosmap import MAX_YAML_BYTES

    if len(data) > MAX_YAML_BYTES:
        raise ApiError(413, "payload_too_large", f"the map YAML part {part!r} has more than {MAX_YAML_BYTES} "
                       f"bytes (a map_server YAML is a few hundred bytes)", field=part, limit=MAX_YAML_BYTES)


def _check_pixels(w: int, h: int, max_pixels: int, part: str, member: str | None = None) -> None:
    if w * h > max_pixels:
        where = f"part {part!r}" + (f", zip member {member!r}" if member else "")
        raise ApiError(413, "payload_too_large", f"the map ({where}) is {w}x{h} = {w * h} pixels, more than the "
                       f"limit max_map_pixels={max_pixels}", field=part, width=w, height=h, limit=max_pixels,
                       **({"member": member} if member else {}))
