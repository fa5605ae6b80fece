"""Checks of the points a library caller hands to the path functions (key_nodes, smooth_apf, the metrics).

They run at the Python boundary, once, on the public entry points only (a plan passes its own arrays to the
unchecked internals). The compiled kernels index the map with the points as they are, without bounds checks:
a NaN (cast to the smallest int) or an off-map cell read outside the arrays (a segfault), and a point 1e12
cells away had a cost walk step through every cell on its way (a hang).
"""

from __future__ import annotations

from collections.abc import Mapping, Set
from typing import Any

import numpy as np

from .errors import InvalidArgumentError


def unordered(point: object) -> bool:
    """Whether ``point`` is a set or a mapping: unpacking one as ``x, y`` gives its elements in hash order,
    so ``{5, 3}`` would be the point (3, 5)."""
    return isinstance(point, (Set, Mapping))


def polyline(points: Any, name: str, *, allow_empty: bool = False) -> np.ndarray:
    """``points`` as a C-contiguous float64 ``(N, 2)`` array of finite numbers (an empty one only when
    ``allow_empty``), else InvalidArgumentError naming ``name`` (``name[i]`` for a bad point)."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        arr = None
    if arr is not None and arr.size == 0 and allow_empty:
        return np.zeros((0, 2), dtype=np.float64)
    if arr is None or arr.ndim != 2 or arr.shape[1] != 2 or len(arr) == 0:
        shape = "not numbers" if arr is None else f"shape {arr.shape}"
        raise InvalidArgumentError(f"{name} must be a non-empty (N, 2) array of [x, y] points, got {shape}",
                                   field=name, value=shape)
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        i = int(np.argmin(finite))
        raise InvalidArgumentError(f"{name}[{i}] must be finite numbers, got {arr[i].tolist()}", field=f"{name}[{i}]",
                                   value=repr(arr[i].tolist()))
    return np.ascontiguousarray(arr)


def on_map(points: np.ndarray, name: str, width: int, height: int, *, margin: float = 0.0) -> None:
    """InvalidArgumentError naming ``name[i]`` unless every point lies in ``[-margin, W - 1 + margin] x
    [-margin, H - 1 + margin]`` (the cell centres' extent, grown by ``margin``)."""
    inside = (points[:, 0] >= -margin) & (points[:, 0] <= width - 1 + margin) & \
        (points[:, 1] >= -margin) & (points[:, 1] <= height - 1 + margin)
    if not inside.all():
        i = int(np.argmin(inside))
        raise InvalidArgumentError(f"{name}[{i}] {points[i].tolist()} is outside the map ({width}x{height}, x in "
                                   f"[0, {width - 1}], y in [0, {height - 1}])", field=f"{name}[{i}]",
                                   value=points[i].tolist())


def grid_cells(points: Any, name: str, passable: np.ndarray) -> np.ndarray:
    """``points`` as C-contiguous int32 ``(N, 2)`` cells ``[x, y]`` of a grid path: integer-valued, on the map
    and usable in ``passable`` (the padded mask), else InvalidArgumentError naming ``name[i]``."""
    arr = polyline(points, name)
    whole = (arr == np.round(arr)).all(axis=1)
    if not whole.all():
        i = int(np.argmin(whole))
        raise InvalidArgumentError(f"{name}[{i}] must be integer cells [x, y], got {arr[i].tolist()}",
                                   field=f"{name}[{i}]", value=arr[i].tolist())
    height, width = passable.shape[0] - 2, passable.shape[1] - 2
    on_map(arr, name, width, height)
    cells = arr.astype(np.int32)
    usable = passable[cells[:, 1] + 1, cells[:, 0] + 1] != 0
    if not usable.all():
        i = int(np.argmin(usable))
        raise InvalidArgumentError(f"{name}[{i}] {cells[i].tolist()} is not a usable cell (an obstacle, or "
                                   f"within the robot radius of one): a grid path runs through usable cells",
                                   field=f"{name}[{i}]", value=cells[i].tolist())
    return np.ascontiguousarray(cells)
