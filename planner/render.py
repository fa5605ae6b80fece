"""Draw a plan on its map (OpenCV): the picture the CLI writes and the service returns."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .errors import InvalidArgumentError

if TYPE_CHECKING:  # render_scale is pure: the service checks it in a process without OpenCV
    from .grid import Grid
    from .planning import PlanResult

# BGR colours, chosen to stay apart for colour-blind readers
FREE, BLOCKED = (255, 255, 255), (40, 40, 40)
GRID_PATH = (230, 160, 60)     # light blue: the A* cells
KEY_PATH = (40, 120, 240)      # orange: key nodes and their straight segments
SMOOTH_PATH = (60, 170, 20)    # green: the smoothed path
START, GOAL = (200, 60, 200), (30, 30, 220)


MAX_SCALE = 8


def auto_scale(grid: Grid, target: int = 800) -> int:
    """An integer upscale so the picture is about ``target`` pixels on its longer side (1 for big maps)."""
    return max(1, min(MAX_SCALE, target // max(grid.width, grid.height)))


def render_scale(width: int, height: int, scale: int | None, max_pixels: int | None = None,
                 target: int = 800) -> int:
    """The upscale to draw a ``width`` x ``height`` map with: ``scale``, or about ``target`` pixels on the
    longer side when None; never more than ``max_pixels`` pixels in all (InvalidArgumentError naming
    ``scale``, before anything is drawn). The automatic scale shrinks to fit; only a map larger than
    ``max_pixels`` itself cannot be drawn."""
    cells = width * height
    if scale is None:
        s = max(1, min(MAX_SCALE, target // max(width, height)))
        if max_pixels is not None:
            while s > 1 and cells * s * s > max_pixels:
                s -= 1
        if max_pixels is None or cells <= max_pixels:
            return s
        raise InvalidArgumentError(f"the map ({width}x{height} = {cells} cells) is larger than the render limit "
                                   f"max_render_pixels={max_pixels} even at scale=1", field="scale", value=1,
                                   limit=max_pixels)
    # an integer, not whatever int() takes: 2.7 drew at 2, "x" and NaN were a ValueError, inf an OverflowError
    if isinstance(scale, (bool, np.bool_)) or not isinstance(scale, (int, np.integer)) or not 1 <= scale <= MAX_SCALE:
        raise InvalidArgumentError(f"scale={scale!r} must be an integer in [1, {MAX_SCALE}]", field="scale",
                                   value=repr(scale))
    s = int(scale)
    if max_pixels is not None and cells * s * s > max_pixels:
        raise InvalidArgumentError(f"scale={s} would draw {width * s}x{height * s} = {cells * s * s} pixels, more "
                                   f"than max_render_pixels={max_pixels}; use a smaller scale (or leave it out)",
                                   field="scale", value=s, limit=max_pixels)
    return s


def render(grid: Grid, result: PlanResult | None = None, *, scale: int | None = None,
           max_pixels: int | None = None) -> np.ndarray:
    """The map (and the plan, if given) as a BGR ``uint8`` image, upscaled ``scale`` times (see
    :func:`render_scale` for the default and the ``max_pixels`` bound)."""
    import cv2  # here, not at the top: render_scale is checked where OpenCV is not loaded

    from .planning import PlanResult

    if result is not None and not isinstance(result, PlanResult):  # a string was an AttributeError
        raise InvalidArgumentError(f"result must be a PlanResult or None, got {type(result).__name__}",
                                   field="result", value=repr(result)[:80])
    s = render_scale(grid.width, grid.height, scale, max_pixels)
    img = np.where(grid.free[..., None], np.uint8(FREE), np.uint8(BLOCKED)).astype(np.uint8)
    img = cv2.resize(img, (grid.width * s, grid.height * s), interpolation=cv2.INTER_NEAREST)
    if result is None:
        return img
    width = max(1, s // 2)

    def px(points: np.ndarray) -> np.ndarray:
        # cell (x, y) covers image pixels [x*s, (x+1)*s): its centre is at (x + 0.5) * s
        return np.round((np.asarray(points, dtype=np.float64) + 0.5) * s).astype(np.int32).reshape(-1, 1, 2)

    cv2.polylines(img, [px(result.grid_path)], False, GRID_PATH, width, cv2.LINE_AA)
    cv2.polylines(img, [px(result.key_nodes)], False, KEY_PATH, width, cv2.LINE_AA)
    cv2.polylines(img, [px(result.waypoints)], False, SMOOTH_PATH, width + 1, cv2.LINE_AA)
    for (x, y) in px(result.key_nodes)[:, 0]:
        cv2.circle(img, (int(x), int(y)), width + 2, KEY_PATH, -1, cv2.LINE_AA)
    for point, colour in ((result.start, START), (result.goal, GOAL)):
        (x, y), = px(np.array([point]))[:, 0]
        cv2.circle(img, (int(x), int(y)), width + 4, colour, -1, cv2.LINE_AA)
    return img


def encode_png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:  # pragma: no cover - OpenCV always encodes a uint8 image
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
