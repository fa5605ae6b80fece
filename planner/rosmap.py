"""ROS map_server maps: a YAML file (image, resolution, origin, negate, occupied_thresh, free_thresh, mode)
with its PGM/PNG image, as separate files or bytes, or together in a zip."""

from __future__ import annotations

import io
import os
import struct
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from .errors import InvalidMapError
from .grid import Grid

#: map_server's defaults for the optional keys
DEFAULTS = {"negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}
MODES = ("trinary", "scale")
#: Largest map YAML, bytes: a map_server YAML is a few hundred bytes, so a larger one is refused unparsed.
MAX_YAML_BYTES = 64 << 10
#: Default bound on the bytes a zip unpacks to, all members together (the service passes its upload limit).
MAX_ZIP_BYTES = 64 << 20
#: Most members a map zip may list (its YAML, the image, perhaps a folder or a README) ...
MAX_ZIP_MEMBERS = 64
#: ... and the largest central directory, bytes, checked before it is parsed into one object per member.
MAX_ZIP_DIRECTORY = 64 << 10
#: Zip compression methods read: deflate's inflater takes an output bound; bzip2's and LZMA's in zipfile
#: do not, so one small read could inflate to gigabytes.
ZIP_METHODS = {zipfile.ZIP_STORED: "stored", zipfile.ZIP_DEFLATED: "deflate"}
#: Bytes inflated per read; the image's header is checked after the first read.
_CHUNK = 64 << 10
#: Called with a zip image's member name and first bytes before the rest is inflated (the service's pixel
#: limit); raises to refuse it.
HeadCheck = Callable[[str, bytes], None]
# what a corrupt member raises from zipfile: bad CRC, bad deflate data, truncated, unsupported, encrypted
_MEMBER_ERRORS = (zipfile.BadZipFile, zlib.error, NotImplementedError, RuntimeError, EOFError, ValueError,
                  OSError, struct.error)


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


def read_map_yaml(data: bytes, *, name: str = "yaml") -> dict[str, object]:
    """A map YAML document (``name`` says which, for the message), refused unparsed past MAX_YAML_BYTES."""
    if len(data) > MAX_YAML_BYTES:
        raise InvalidMapError(f"the map YAML {name!r} has {len(data)} bytes, more than the {MAX_YAML_BYTES}-"
                              f"byte limit (a map_server YAML is a few hundred bytes)", field=name,
                              size=len(data), limit=MAX_YAML_BYTES)
    return parse_map_yaml(bytes(data).decode("utf-8", errors="replace"))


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
    name = "yaml"
    if isinstance(yaml, (str, os.PathLike)):
        base, name = Path(yaml).parent, os.fspath(yaml)
        yaml = _read(yaml, limit=MAX_YAML_BYTES + 1)
    meta = read_map_yaml(bytes(yaml), name=name)
    if image is None:
        file = meta.get("image")
        if not isinstance(file, str) or base is None:
            raise InvalidMapError("map YAML: give the image (its 'image' key names a file next to the YAML)",
                                  field="image")
        image = base / file
    data = _read(image) if isinstance(image, (str, os.PathLike)) else bytes(image)
    return ros_map_grid(meta, data, allow_unknown=allow_unknown)


def ros_map_grid(meta: dict[str, object], image: bytes, *, allow_unknown: bool = False) -> Grid:
    """The grid of a ROS map from its parsed YAML (:func:`read_map_yaml`) and its image bytes."""
    gray = cv2.imdecode(np.frombuffer(image, dtype=np.uint8), cv2.IMREAD_GRAYSCALE) if image else None
    if gray is None:
        raise InvalidMapError(f"could not decode the map image ({len(image)} bytes): expected PGM or PNG",
                              field="image", size=len(image))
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


def read_ros_zip(data: bytes, *, max_bytes: int = MAX_ZIP_BYTES,
                 check_image: HeadCheck | None = None) -> tuple[dict[str, object], bytes]:
    """The parsed YAML and the image bytes of a zip holding one map YAML and the image it names.

    Bounded before anything is large: at most MAX_ZIP_MEMBERS members (and a MAX_ZIP_DIRECTORY-byte
    central directory); the YAML at most MAX_YAML_BYTES; the members together unpack to at most
    ``max_bytes``, counted while they inflate (a member stops at the first chunk past it, whatever its header
    claims); ``check_image`` sees the image's first bytes before the rest is inflated. A corrupt member (bad
    CRC or deflate data, an unsupported compression method, encryption) is an InvalidMapError naming it."""
    _check_directory(data)
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
    except _MEMBER_ERRORS as exc:
        raise InvalidMapError(f"not a readable zip archive: {exc}", field="file") from None
    with archive:
        members = archive.infolist()
        if len(members) > MAX_ZIP_MEMBERS:
            raise InvalidMapError(f"the map zip has {len(members)} members, more than {MAX_ZIP_MEMBERS} (a map zip "
                                  f"holds its YAML and its image)", field="file", members=len(members))
        yamls = [i for i in members if i.filename.lower().endswith((".yaml", ".yml"))]
        if len(yamls) != 1:
            raise InvalidMapError(f"a map zip must hold exactly one .yaml file, found {len(yamls)}",
                                  files=[i.filename for i in members][:20])
        text = _member(archive, yamls[0], min(MAX_YAML_BYTES, max_bytes), "the limit for a map YAML (a map_server "
                       "YAML is a few hundred bytes)" if max_bytes > MAX_YAML_BYTES else "the upload limit")
        meta = read_map_yaml(text, name=yamls[0].filename)
        name = meta.get("image")
        if not isinstance(name, str) or not name:
            raise InvalidMapError(f"the map YAML {yamls[0].filename!r} has no 'image' naming the image file, got "
                                  f"{name!r}", field="image", value=repr(name))
        folder = os.path.dirname(yamls[0].filename)
        wanted = {os.path.join(folder, name), name, os.path.basename(name)}
        images = [i for i in members if i.filename in wanted]
        if not images:
            raise InvalidMapError(f"the map zip has no image {name!r} named by its YAML", field="image",
                                  value=repr(name))
        image = _member(archive, images[0], max_bytes - len(text), "the upload limit (all members together)",
                        check_head=check_image)
        return meta, image


def load_ros_zip(data: bytes, *, allow_unknown: bool = False) -> Grid:
    """A zip with one map YAML and the image it names."""
    meta, image = read_ros_zip(data)
    return ros_map_grid(meta, image, allow_unknown=allow_unknown)


def _check_directory(data: bytes) -> None:
    """Refuse a zip whose central directory is too large before zipfile builds an object per entry."""
    end = data.rfind(b"PK\x05\x06", max(0, len(data) - (22 + 0xFFFF)))
    if end < 0 or end + 22 > len(data):
        return  # no end record: zipfile says "not a zip"
    entries, size = struct.unpack("<HI", data[end + 10:end + 16])
    if entries > MAX_ZIP_MEMBERS or size > MAX_ZIP_DIRECTORY:
        raise InvalidMapError(f"the map zip lists {entries} members in a {size}-byte central directory, more than "
                              f"{MAX_ZIP_MEMBERS} members or {MAX_ZIP_DIRECTORY} bytes (a map zip holds its YAML "
                              f"and its image)", field="file", members=entries, size=size)


def _member(archive: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int, what: str, *,
            check_head: HeadCheck | None = None) -> bytes:
    """A member's bytes, inflated in chunks and refused at the first chunk past ``limit``."""
    name = info.filename
    if info.compress_type not in ZIP_METHODS:
        raise InvalidMapError(f"zip member {name!r} uses compression method {info.compress_type}: map zips may use "
                              f"only {' or '.join(ZIP_METHODS.values())}", field="file", member=name,
                              value=info.compress_type)
    if info.flag_bits & 0x1:
        raise InvalidMapError(f"zip member {name!r} is encrypted: map zips must not be", field="file", member=name)
    if info.file_size > limit:
        raise InvalidMapError(f"zip member {name!r} unpacks to {info.file_size} bytes (its header says), more than "
                              f"{limit} bytes, {what}", field="file", member=name, size=info.file_size, limit=limit)
    out, checked = io.BytesIO(), check_head is None
    try:
        with archive.open(info) as fh:
            while chunk := fh.read(_CHUNK):
                if out.tell() + len(chunk) > limit:
                    raise InvalidMapError(f"zip member {name!r} unpacks to more than {limit} bytes, {what}",
                                          field="file", member=name, limit=limit)
                out.write(chunk)
                if not checked:  # the first chunk holds the image header: refuse a bomb before inflating it
                    check_head(name, out.getvalue())  # type: ignore[misc]
                    checked = True
    except _MEMBER_ERRORS as exc:
        raise InvalidMapError(f"zip member {name!r} is corrupt or unreadable: {exc}", field="file",
                              member=name) from None
    data = out.getvalue()
    if not checked:  # an empty member
        check_head(name, data)  # type: ignore[misc]
    return data


def _read(path: str | os.PathLike[str], *, limit: int = -1) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(limit)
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
