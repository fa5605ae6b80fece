"""Map uploads: the format and the size from the file header, before anything is decoded.

A decompression bomb (a tiny PNG that inflates to gigapixels) is refused from its header; OpenCV's own
limit (``OPENCV_IO_MAX_IMAGE_PIXELS``, set by the service in every process) is the second guard.
"""

from __future__ import annotations

from .errors import ApiError


def sniff(data: bytes) -> tuple[str, int, int]:
    """(format, width, height) of a map file (:func:`planner.io.image_size`, the loader's own header reader:
    the size checked is the size loaded); ApiError 400 for an empty or malformed header, 415 otherwise."""
    from planner.errors import InvalidMapError
    from planner.io import UnsupportedFormatError, image_size

    try:
        return image_size(data)
    except UnsupportedFormatError as exc:
        raise ApiError(415, "unsupported_media_type", exc.message, **exc.details) from None
    except InvalidMapError as exc:
        details = dict(exc.details)
        if data.lstrip()[:5].lower() == b"type ":
            details.setdefault("format", "movingai")
        raise ApiError(400, "invalid_map", exc.message, **details) from None


def check(data: bytes, *, max_bytes: int, max_pixels: int, part: str = "file") -> tuple[str, int, int]:
    """Sniff and enforce the byte and pixel limits (413 payload_too_large); ``part`` names the upload part."""
    check_size(data, max_bytes=max_bytes, part=part)
    try:
        kind, w, h = sniff(data)
    except ApiError as exc:
        if part != "file":  # name the part (the map's own part keeps its historical message)
            exc.message = f"part {part!r}: {exc.message}"
            exc.details.setdefault("field", part)
        raise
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


def check_mask(data: bytes, *, max_bytes: int, max_pixels: int, part: str = "mask") -> None:
    """A mask part: an image (not a Moving AI map) within the byte and pixel limits, from its header."""
    kind, _, _ = check(data, max_bytes=max_bytes, max_pixels=max_pixels, part=part)
    if kind == "movingai":
        raise ApiError(400, "invalid_map", f"part {part!r}: a Moving AI map is not a mask image (send a PNG/PGM "
                       f"whose pixels are 0 free, 1-99 weight, 100 keep-out, 255 unknown)", field=part,
                       format=kind)


def check_yaml(data: bytes, *, part: str = "yaml") -> None:
    """A ROS map YAML part: at most MAX_YAML_BYTES (a map_server YAML is a few hundred bytes), refused unparsed."""
    from planner.io import MAX_YAML_BYTES

    if len(data) > MAX_YAML_BYTES:
        raise ApiError(413, "payload_too_large", f"the map YAML part {part!r} has more than {MAX_YAML_BYTES} "
                       f"bytes (a map_server YAML is a few hundred bytes)", field=part, limit=MAX_YAML_BYTES)


def _check_pixels(w: int, h: int, max_pixels: int, part: str, member: str | None = None) -> None:
    if w * h > max_pixels:
        where = f"part {part!r}" + (f", zip member {member!r}" if member else "")
        raise ApiError(413, "payload_too_large", f"the map ({where}) is {w}x{h} = {w * h} pixels, more than the "
                       f"limit max_map_pixels={max_pixels}", field=part, width=w, height=h, limit=max_pixels,
                       **({"member": member} if member else {}))
