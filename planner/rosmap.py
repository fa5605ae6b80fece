"""ROS map_server maps: a YAML file (image, resolution, origin, negate, occupied_thresh, free_thresh, mode)
with its PGM/PNG image, as separate files or bytes, or together in a zip."""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import cv2
import numpy as np

from .errors import InvalidMapError
from .grid import Grid

#: map_server's defaults for the optional keys
DEFAULTS = {"negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}
MODES = ("trinary", "scale")
#: Largest member of a zip we read (its header says; the read is bounded too).
MAX_ZIP_MEMBER = 64 << 20


def parse_map_yaml(text: str) -> dict[str, object]:
    """The flat ``key: value`` YAML that map_server writes: numbers, strings and ``[a, b, c]`` lists."""
    out: dict[str, object] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.split(" #", 1)[0].strip()
        if not line or line.startswith("#"):
            continue
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise InvalidMapError(f"map YAML line {number}: expected 'key: value', got {raw.strip()!r}",
                                  line=number)
        out[key.strip()] = _scalar(value.strip(), key.strip())
    return out


def _scalar(value: str, key: str) -> object:
    if value.startswith("[") and value.endswith("]"):
        return [_scalar(v.strip(), key) for v in value[1:-1].split(",") if v.strip()]
    if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
        return value[1:-1]
    for cast in (int, float):
        try:
            return cast(value)
        except ValueError:
            pass
    return value


def _number(meta: dict[str, object], key: str, low: float, high: float) -> float:
    value = meta.get(key, DEFAULTS.get(key))
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (low <= value <= high) \
            or not np.isfinite(value):
        raise InvalidMapError(f"map YAML: {key} must be a number in [{low}, {high}], got {value!r}", field=key,
                              value=repr(value))
    return float(value)


def occupancy_from_image(gray: np.ndarray, meta: dict[str, object], *, allow_unknown: bool = False) -> np.ndarray:
    """Free cells (True) by map_server's rule: p = (255 - v) / 255 (or v / 255 with negate), occupied above
    occupied_thresh, free below free_thresh, unknown between (blocked unless ``allow_unknown``)."""
    negate = meta.get("negate", DEFAULTS["negate"])
    if negate not in (0, 1, True, False):
        raise InvalidMapError(f"map YAML: negate must be 0 or 1, got {negate!r}", field="negate", value=repr(negate))
    occupied = _number(meta, "occupied_thresh", 0.0, 1.0)
    free = _number(meta, "free_thresh", 0.0, 1.0)
    if free > occupied:
        raise InvalidMapError(f"map YAML: free_thresh={free} is above occupied_thresh={occupied}",
                              field="free_thresh", value=free)
    mode = meta.get("mode", DEFAULTS["mode"])
    if mode not in MODES:
        raise InvalidMapError(f"map YAML: mode {mode!r} is not supported (use one of {', '.join(MODES)})",
                              field="mode", value=repr(mode))
    v = gray.astype(np.float32) / 255.0
    p = v if negate else 1.0 - v
    is_free = p < free
    unknown = ~is_free & ~(p > occupied)
    return is_free | (unknown & allow_unknown)


def load_ros_map(yaml: str | os.PathLike[str] | bytes, image: str | os.PathLike[str] | bytes | None = None, *,
                 allow_unknown: bool = False) -> Grid:
    """Load a ROS map: ``yaml`` is the YAML file's path or bytes; ``image`` its image (path or bytes), by default
    the file the YAML's ``image`` key names next to the YAML. A zip holding both is read by :func:`load_map`."""
    base: Path | None = None
    if isinstance(yaml, (str, os.PathLike)):
        base = Path(yaml).parent
        yaml = _read(yaml)
    meta = parse_map_yaml(bytes(yaml).decode("utf-8", errors="replace"))
    if image is None:
        name = meta.get("image")
        if not isinstance(name, str) or base is None:
            raise InvalidMapError("map YAML: give the image (its 'image' key names a file next to the YAML)",
                                  field="image")
        image = base / name
    data = _read(image) if isinstance(image, (str, os.PathLike)) else bytes(image)
    gray = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
    if gray is None:
        raise InvalidMapError(f"could not decode the map image ({len(data)} bytes): expected PGM or PNG",
                              field="image", size=len(data))
    resolution = _number(meta, "resolution", 1e-9, 1e6) if "resolution" in meta else None
    if resolution is None:
        raise InvalidMapError("map YAML: resolution (metres per cell) is missing", field="resolution")
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if not (isinstance(origin, list) and len(origin) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v) for v in origin)):
        raise InvalidMapError(f"map YAML: origin must be [x, y, yaw], got {origin!r}", field="origin",
                              value=repr(origin))
    free = occupancy_from_image(gray, meta, allow_unknown=allow_unknown)
    return Grid.from_free(free, resolution=resolution, origin=tuple(float(v) for v in origin))


def read_ros_zip(data: bytes) -> tuple[bytes, bytes]:
    """The (YAML, image) bytes of a zip holding one map YAML and the image it names (sizes bounded)."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as exc:
        raise InvalidMapError(f"not a readable zip archive: {exc}") from exc
    with archive:
        yamls = [i for i in archive.infolist() if i.filename.lower().endswith((".yaml", ".yml"))]
        if len(yamls) != 1:
            raise InvalidMapError(f"a map zip must hold exactly one .yaml file, found {len(yamls)}",
                                  files=[i.filename for i in archive.infolist()][:20])
        text = _member(archive, yamls[0])
        name = parse_map_yaml(text.decode("utf-8", errors="replace")).get("image")
        folder = os.path.dirname(yamls[0].filename)
        wanted = {os.path.join(folder, str(name)), str(name), os.path.basename(str(name))}
        images = [i for i in archive.infolist() if i.filename in wanted]
        if not images:
            raise InvalidMapError(f"the map zip has no image {name!r} named by its YAML", field="image",
                                  value=repr(name))
        return text, _member(archive, images[0])


def load_ros_zip(data: bytes, *, allow_unknown: bool = False) -> Grid:
    """A zip with one map YAML and the image it names."""
    yaml, image = read_ros_zip(data)
    return load_ros_map(yaml, image, allow_unknown=allow_unknown)


def _member(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> bytes:
    if info.file_size > MAX_ZIP_MEMBER:
        raise InvalidMapError(f"zip member {info.filename!r} unpacks to {info.file_size} bytes, over the "
                              f"{MAX_ZIP_MEMBER}-byte limit", field="file", value=info.filename)
    with archive.open(info) as fh:
        data = fh.read(MAX_ZIP_MEMBER + 1)
    if len(data) > MAX_ZIP_MEMBER:
        raise InvalidMapError(f"zip member {info.filename!r} is over the {MAX_ZIP_MEMBER}-byte limit")
    return data


def _read(path: str | os.PathLike[str]) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise InvalidMapError(f"cannot read map file {os.fspath(path)!r}: {exc.strerror}",
                              path=os.fspath(path)) from exc


def occupancy_values(gray: np.ndarray, meta: dict[str, object]) -> np.ndarray:
    """map_server's OccupancyGrid values (int16: 0-100, -1 unknown) of a grey image for the YAML's mode:
    trinary (100 above occupied_thresh, 0 below free_thresh, else -1), scale (the same ends, and
    ``rint((p - free_thresh) / (occupied_thresh - free_thresh) * 100)`` between them), or raw (the pixel
    value itself when it is 0-100, else -1; negate does not apply). p = 1 - v/255, or v/255 with negate.
    (Images are read grey, so scale mode's "transparent is unknown" does not apply.)"""
    mode = meta.get("mode", DEFAULTS["mode"])
    if mode == "raw":
        v = gray.astype(np.int16)
        return np.where(v <= 100, v, -1).astype(np.int16)
    if mode not in MODES:
        raise InvalidMapError(f"map YAML: mode {mode!r} is not supported (use trinary, scale or raw)",
                              field="mode", value=repr(mode))
    negate = meta.get("negate", DEFAULTS["negate"])
    if negate not in (0, 1, True, False):
        raise InvalidMapError(f"map YAML: negate must be 0 or 1, got {negate!r}", field="negate", value=repr(negate))
    occupied = _number(meta, "occupied_thresh", 0.0, 1.0)
    free = _number(meta, "free_thresh", 0.0, 1.0)
    if free > occupied:
        raise InvalidMapError(f"map YAML: free_thresh={free} is above occupied_thresh={occupied}",
                              field="free_thresh", value=free)
    shade = gray.astype(np.float64) / 255.0
    p = shade if negate else 1.0 - shade
    out = np.full(gray.shape, -1, dtype=np.int16)
    if mode == "scale" and occupied > free:
        out = np.rint((p - free) / (occupied - free) * 100.0).astype(np.int16)
    out[p > occupied] = 100
    out[p < free] = 0
    return out
