"""Jobs the map decoder tests run in the decoder's processes (module-level, so a spawned process can import
them; nothing heavy imported)."""

from __future__ import annotations

import os
import time
from pathlib import Path


def hold(folder: str, name: str) -> int:
    """Say it runs (a file named after the job holding this process's pid), then wait for ``folder/go``."""
    Path(folder, name).write_text(str(os.getpid()))
    end = time.monotonic() + 30
    while not Path(folder, "go").exists() and time.monotonic() < end:
        time.sleep(0.01)
    return os.getpid()


def die() -> None:
    """A decoder that crashes hard (as a codec bug or an OOM kill would)."""
    os._exit(3)


def decoded_shape(data: bytes) -> tuple[str | None, list[int] | None]:
    """The process's OpenCV limit setting, and the shape OpenCV decodes ``data`` to (None: it refused)."""
    import cv2
    import numpy as np

    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    except cv2.error:  # over CV_IO_MAX_IMAGE_PIXELS
        img = None
    return os.environ.get("OPENCV_IO_MAX_IMAGE_PIXELS"), None if img is None else list(img.shape)
