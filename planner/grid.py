"""Occupancy grids: loading maps and the per-map data every query shares.

A :class:`Grid` is immutable. The derived arrays the planner needs (the Euclidean distance field and the
passable mask for a given robot radius) are computed on first use, kept on the grid and shared by every
query on it, so a service that caches grids by ``map_id`` caches the fields with them.

Internally those arrays are *padded* by one blocked cell on every side: the map's edge is a wall for the
distance field and for the robot radius, and the compiled kernels need no bounds checks.
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Union

import cv2
import numpy as np

from .errors import InvalidArgumentError, InvalidMapError

MapSource = Union[str, "os.PathLike[str]", bytes, bytearray, memoryview, np.ndarray]

#: Fixed threshold used when Otsu's method cannot apply (an image of a single grey level).
DEFAULT_THRESHOLD = 127
#: Robot radii whose passable masks a grid keeps at once (each costs H*W bytes).
_MAX_CACHED_RADII = 8
_MOVINGAI_PASSABLE = np.frombuffer(b".GS", dtype=np.uint8)


def _map_id(free: np.ndarray, resolution: float | None, origin: tuple[float, float, float] | None) -> str:
    """Content hash of the occupancy: the same cells give the same id whatever the file format. A map with
    a resolution (a ROS map) also hashes its resolution and origin, which give its cells a place in metres."""
    h = hashlib.blake2b(digest_size=16)
    h.update(b"fusion-grid-v1:%d:%d:" % free.shape)
    h.update(np.packbits(free, axis=None).tobytes())
    if resolution is not None:
        h.update(repr((float(resolution), tuple(float(v) for v in origin or (0.0, 0.0, 0.0)))).encode())
    return h.hexdigest()


class _Derived:
    """Lazily computed per-map arrays (thread-safe; computed at most once each)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.field: np.ndarray | None = None
        self.passable: OrderedDict[float, np.ndarray] = OrderedDict()
        self.components: OrderedDict[float, np.ndarray] = OrderedDict()

    def per_radius(self, cache: OrderedDict[float, np.ndarray], robot_radius: float,
                   compute: Callable[[float], np.ndarray]) -> np.ndarray:
        """A small LRU of read-only arrays by robot radius (a user may ask for many radii)."""
        key = float(robot_radius)
        with self.lock:
            found = cache.get(key)
            if found is not None:
                cache.move_to_end(key)
                return found
        value = compute(key)  # outside the lock: it may take the field, which takes the lock
        value.setflags(write=False)
        with self.lock:
            cache[key] = value
            while len(cache) > _MAX_CACHED_RADII:
                cache.popitem(last=False)
        return value


@dataclass(frozen=True, eq=False)
class Grid:
    """A binary occupancy grid. ``free[y, x]`` is True where cell ``(x, y)`` is passable.

    Coordinates are ``(x, y)`` = (column, row), origin top-left; cell ``(x, y)`` is centred at point
    ``(x, y)``. ``resolution`` (metres per cell) and ``origin`` (the world pose ``(x, y, yaw)`` of the
    lower-left corner of the lower-left cell, ROS map_server convention, y up) are set when the map format
    gives them, else ``None``.
    """

    free: np.ndarray
    map_id: str
    resolution: float | None = None
    origin: tuple[float, float, float] | None = None
    _derived: _Derived = field(default_factory=_Derived, repr=False, compare=False)

    @classmethod
    def from_free(cls, free: np.ndarray, *, resolution: float | None = None,
                  origin: tuple[float, float, float] | None = None) -> Grid:
        free = np.ascontiguousarray(free, dtype=bool)
        if free.ndim != 2 or free.shape[0] == 0 or free.shape[1] == 0:
            raise InvalidMapError(f"a map must be a non-empty 2-D grid, got shape {free.shape}",
                                  shape=list(free.shape))
        if resolution is not None and not (np.isfinite(resolution) and resolution > 0):
            raise InvalidMapError(f"resolution must be a positive number of metres per cell, got {resolution!r}",
                                  field="resolution", value=repr(resolution))
        if resolution is not None and origin is None:
            origin = (0.0, 0.0, 0.0)
        free = free.copy()
        free.setflags(write=False)
        return cls(free=free, map_id=_map_id(free, resolution, origin), resolution=resolution,
                   origin=None if origin is None else tuple(float(v) for v in origin))

    def cell_to_world(self, points: np.ndarray) -> np.ndarray:
        """Pixel points ``[x, y]`` to world metres (needs a resolution)."""
        res, (ox, oy, yaw) = self._georef()
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        mx = (p[:, 0] + 0.5) * res
        my = (self.height - 0.5 - p[:, 1]) * res
        c, s = np.cos(yaw), np.sin(yaw)
        return np.column_stack((ox + c * mx - s * my, oy + s * mx + c * my))

    def world_to_cell(self, points: np.ndarray) -> np.ndarray:
        """World metres to (real-valued) pixel points ``[x, y]``; round them for the cell."""
        res, (ox, oy, yaw) = self._georef()
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        dx, dy = p[:, 0] - ox, p[:, 1] - oy
        c, s = np.cos(yaw), np.sin(yaw)
        mx, my = c * dx + s * dy, -s * dx + c * dy
        return np.column_stack((mx / res - 0.5, self.height - 0.5 - my / res))

    def _georef(self) -> tuple[float, tuple[float, float, float]]:
        if self.resolution is None:
            raise InvalidArgumentError("this map has no resolution, so it has no world frame: plan in pixels "
                                       "or load a map with a resolution (a ROS map YAML)", field="frame",
                                       value="world")
        return self.resolution, self.origin or (0.0, 0.0, 0.0)

    @property
    def width(self) -> int:
        return int(self.free.shape[1])

    @property
    def height(self) -> int:
        return int(self.free.shape[0])

    @property
    def free_fraction(self) -> float:
        return float(np.count_nonzero(self.free)) / self.free.size

    @property
    def has_field(self) -> bool:
        """Whether the distance field is already computed (a cache hit for the next plan)."""
        return self._derived.field is not None

    @property
    def nbytes(self) -> int:
        """Memory held by this grid and its derived arrays, for byte-bounded caches."""
        d = self._derived
        total = self.free.nbytes
        if d.field is not None:
            total += d.field.nbytes
        total += sum(a.nbytes for a in d.passable.values())
        total += sum(a.nbytes for a in d.components.values())
        return total

    def contains(self, x: int, y: int) -> bool:
        return 0 <= x < self.width and 0 <= y < self.height

    def distance_field(self) -> np.ndarray:
        """Euclidean distance from each cell centre to the nearest blocked cell centre (map edge = blocked).

        float32 ``[H, W]``, read-only; 0 on blocked cells.
        """
        return self._padded_field()[1:-1, 1:-1]

    def _padded_field(self) -> np.ndarray:
        d = self._derived
        if d.field is None:
            with d.lock:
                if d.field is None:
                    padded = np.zeros((self.height + 2, self.width + 2), dtype=np.uint8)
                    padded[1:-1, 1:-1] = self.free
                    # DIST_MASK_PRECISE is the exact Euclidean transform (Felzenszwalb & Huttenlocher).
                    dist = cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                    dist = np.ascontiguousarray(dist, dtype=np.float32)
                    dist.setflags(write=False)
                    d.field = dist
        return d.field

    def _padded_passable(self, robot_radius: float) -> np.ndarray:
        """uint8 ``[H+2, W+2]``: 1 where a cell centre is farther than ``robot_radius`` from every blocked centre."""

        def compute(r: float) -> np.ndarray:
            if r <= 0.0:
                mask = np.zeros((self.height + 2, self.width + 2), dtype=np.uint8)
                mask[1:-1, 1:-1] = self.free
                return mask
            return (self._padded_field() > r).astype(np.uint8)

        return self._derived.per_radius(self._derived.passable, robot_radius, compute)

    def _components(self, robot_radius: float) -> np.ndarray:
        """int32 ``[H+2, W+2]`` labels of the regions a robot of this radius can move within.

        Without corner cutting a diagonal move needs both side cells, so 4-connected regions are exactly
        the 8-connected moves' regions. Label 0 is blocked.
        """

        def compute(r: float) -> np.ndarray:
            return cv2.connectedComponents(self._padded_passable(r), connectivity=4, ltype=cv2.CV_32S)[1]

        return self._derived.per_radius(self._derived.components, robot_radius, compute)


def _threshold(gray: np.ndarray, threshold: float | None) -> np.ndarray:
    if threshold is None:
        if gray.min() == gray.max():
            threshold = DEFAULT_THRESHOLD
        else:
            threshold, _ = cv2.threshold(gray, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return gray > threshold


#: The Moving AI header (type, height, width, then "map") must end within this many bytes.
MOVINGAI_HEADER_BYTES = 4096
_MOVINGAI_KEYS = ("type", "height", "width")


def movingai_header(data: bytes) -> tuple[int, int, int]:
    """(height, width, offset of the first row) from a Moving AI map's header: ``type``, ``height`` and
    ``width`` lines, each at most once, then ``map``. The one parser for the service's size check and the
    load, so the size that is checked is the size that is parsed."""
    seen: dict[str, str] = {}
    pos, number = 0, 0
    head = data[:MOVINGAI_HEADER_BYTES]
    while True:
        end = head.find(b"\n", pos)
        if end < 0:
            missing = [k for k in ("height", "width") if k not in seen]
            what = f"no {'/'.join(repr(k) for k in missing)} line and " if missing else ""
            raise InvalidMapError(f"Moving AI map: {what}no 'map' line in the first {MOVINGAI_HEADER_BYTES} "
                                  f"bytes (the header is 'type', 'height', 'width', then 'map')",
                                  field="header")
        number += 1
        raw = head[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not raw:
            continue
        if raw.lower() == "map":
            break
        parts = raw.split()
        key = parts[0].lower()
        if key not in _MOVINGAI_KEYS or len(parts) != 2:
            raise InvalidMapError(f"Moving AI map: header line {number} {_quote(raw)} is not one of "
                                  f"'type <name>', 'height <rows>', 'width <columns>' or 'map'",
                                  field="header", line=number, value=_quote(raw))
        if key in seen:
            raise InvalidMapError(f"Moving AI map: header line {number} {_quote(raw)} repeats {key!r} "
                                  f"(already {key} {seen[key]}): each header line may appear once",
                                  field=key, line=number, value=_quote(raw))
        seen[key] = parts[1]
    sizes = []
    for key in ("height", "width"):
        if key not in seen:
            raise InvalidMapError(f"Moving AI map: the header has no {key!r} line before 'map'", field=key)
        value = seen[key]
        if not (value.isascii() and value.isdigit() and len(value) <= 12 and int(value) > 0):
            raise InvalidMapError(f"Moving AI map: {key} must be a positive integer, got {_quote(value)}",
                                  field=key, value=_quote(value))
        sizes.append(int(value))
    return sizes[0], sizes[1], pos


def _quote(text: str) -> str:
    return repr(text if len(text) <= 60 else text[:57] + "...")


def _parse_movingai(data: bytes) -> np.ndarray:
    height, width, body = movingai_header(data)
    lines = data[body:].decode("ascii", errors="replace").splitlines()
    rows = [ln.rstrip("\r") for ln in lines[:height]]
    if len(rows) != height:
        raise InvalidMapError(f"Moving AI map: expected {height} rows after 'map' (its height), found {len(rows)}",
                              height=height, rows=len(rows))
    bad = [r for r, row in enumerate(rows) if len(row) < width]
    if bad:
        raise InvalidMapError(f"Moving AI map: row {bad[0]} has fewer than width={width} characters",
                              row=bad[0], width=width)
    cells = np.frombuffer("".join(row[:width] for row in rows).encode("ascii", "replace"), dtype=np.uint8)
    return np.isin(cells, _MOVINGAI_PASSABLE).reshape(height, width)


def _decode_image(data: bytes, threshold: float | None) -> np.ndarray:
    buf = np.frombuffer(data, dtype=np.uint8)
    gray = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
    if gray is None or gray.size == 0:
        raise InvalidMapError(f"could not decode the map: not a PNG/JPEG/BMP/PGM image or Moving AI map "
                              f"({len(data)} bytes)", size=len(data))
    return _threshold(gray, threshold)


def _looks_like_movingai(data: bytes) -> bool:
    return data.lstrip()[:5].lower() == b"type "


def load_map(source: MapSource, *, threshold: float | None = None, invert: bool = False,
             resolution: float | None = None) -> Grid:
    """Load an occupancy grid.

    ``source`` is a file path or the bytes of a PNG/JPEG/BMP/PGM image or a Moving AI ``.map`` file, or a
    numpy array (bool: True = free; uint8: a grey image). Images are read as grayscale and a pixel is free
    when it is brighter than ``threshold``; by default the threshold is Otsu's (127 for a single-level image),
    so dark pixels are obstacles. ``invert=True`` swaps free and blocked. In Moving AI maps ``.``, ``G``, ``S``
    are passable and every other character is blocked (``threshold`` does not apply). A ``.yaml`` path or a
    zip is a ROS map_server map (see :mod:`planner.rosmap`; there its own thresholds apply).
    """
    if threshold is not None and not (0 <= threshold <= 255):
        raise InvalidMapError(f"threshold must be within [0, 255], got {threshold!r}", field="threshold",
                              value=threshold)
    if isinstance(source, np.ndarray):
        free = _from_array(source, threshold)
    else:
        if isinstance(source, (str, os.PathLike)):
            try:
                with open(source, "rb") as fh:
                    data = fh.read()
            except OSError as exc:
                raise InvalidMapError(f"cannot read map file {os.fspath(source)!r}: {exc.strerror}",
                                      path=os.fspath(source)) from exc
        elif isinstance(source, (bytes, bytearray, memoryview)):
            data = bytes(source)
        else:
            raise InvalidMapError(f"unsupported map source of type {type(source).__name__}")
        if not data:
            raise InvalidMapError("the map is empty (0 bytes)", size=0)
        if isinstance(source, (str, os.PathLike)) and os.fspath(source).lower().endswith((".yaml", ".yml")):
            from .rosmap import load_ros_map

            return load_ros_map(source)
        if data[:4] == b"PK\x03\x04":
            from .rosmap import load_ros_zip

            return load_ros_zip(data)
        free = _parse_movingai(data) if _looks_like_movingai(data) else _decode_image(data, threshold)
    if invert:
        free = ~free
    return Grid.from_free(free, resolution=resolution)


def _from_array(arr: np.ndarray, threshold: float | None) -> np.ndarray:
    if arr.ndim != 2:
        raise InvalidMapError(f"a map array must be 2-D [H, W], got shape {arr.shape}", shape=list(arr.shape))
    if arr.size == 0:
        raise InvalidMapError(f"the map array is empty, shape {arr.shape}", shape=list(arr.shape))
    if arr.dtype == bool:
        return arr
    if arr.dtype == np.uint8:
        return _threshold(np.ascontiguousarray(arr), threshold)
    raise InvalidMapError(f"a map array must be bool (True = free) or uint8 (grey image), got dtype {arr.dtype}",
                          dtype=str(arr.dtype))
