"""PNG in the SDK, through Pillow (the SDK must not depend on OpenCV or numba).

``encode_png`` writes 8-bit grayscale. ``decode_png`` returns the 8-bit pixels of a PNG: ``(H, W)`` for
gray (1-bit gray is widened to 0/255), ``(H, W, C)`` for gray+alpha, RGB and RGBA (a palette becomes RGB, or
RGBA when it has transparency); anything that is not an 8-bit PNG raises ``ValueError``.
"""

from __future__ import annotations

import io

import numpy as np

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_AS_IS = {"L", "LA", "RGB", "RGBA"}


def encode_png(image: np.ndarray, *, level: int = 6) -> bytes:
    """PNG bytes of a 2-D ``uint8`` (gray) or ``bool`` (True = white = free) array."""
    from PIL import Image

    arr = np.asarray(image)
    if arr.ndim != 2 or arr.size == 0:
        raise ValueError(f"encode_png needs a non-empty 2-D array, got shape {arr.shape}")
    if arr.dtype == bool:
        arr = arr.astype(np.uint8) * 255
    elif arr.dtype != np.uint8:
        raise ValueError(f"encode_png needs a bool or uint8 array, got dtype {arr.dtype}")
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(arr)).save(buf, format="PNG", compress_level=level)
    return buf.getvalue()


def decode_png(data: bytes) -> np.ndarray:
    """The pixels of a PNG: ``(H, W)`` for gray, ``(H, W, C)`` otherwise, ``uint8``."""
    from PIL import Image, UnidentifiedImageError

    if not bytes(data[:8]) == _SIGNATURE:
        raise ValueError("not a PNG file (bad signature)")
    try:
        with Image.open(io.BytesIO(data), formats=["PNG"]) as img:
            img.load()
            mode = img.mode
            if mode == "1":
                img = img.convert("L")
            elif mode == "P":
                img = img.convert("RGBA" if "transparency" in img.info else "RGB")
            elif mode not in _AS_IS:
                raise ValueError(f"unsupported PNG: Pillow mode {mode} (only 8-bit gray/RGB(A) and palettes "
                                 "are read here)")
            return np.asarray(img, dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:  # Pillow's errors for broken files
        raise ValueError(f"cannot decode the PNG: {exc}") from exc
