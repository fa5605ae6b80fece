"""The worker protocol: what the API process and a planner worker send each other over the pipe.

Small typed dataclasses (pickled, all small), never the answers themselves: a worker encodes each result's
final bytes (JSON for a plan, PNG for a render) and sends them as raw byte messages right after its
``Reply``, so the API process forwards bytes without decoding or re-encoding them. ``Reply.sizes`` says how
many byte messages follow and how long each is, so a large reply can be read off the event loop.

Nothing here imports numpy, numba or OpenCV: both sides import this module.
"""

from __future__ import annotations

import operator
import pickle
from dataclasses import dataclass, field, fields
from typing import Any, Literal, TypeVar

Op = Literal["plan", "render", "costs", "patch", "derive", "validate"]
# costs: the prepared map's cost layer as PNG (no query); patch and validate (no query) take their arguments
# from ``Task.options`` (planner.patch_grid's / planner.validate_path's keywords): a patch answers the new
# version's ``service.store.StoredMap`` encoding after one JSON line (see _worker.patch), a validation the
# ValidateResponse JSON; derive: the same patch, sent by the pool to another worker holding the parent once
# the first made (and stored) the version, so that worker derives it incrementally too (answers no bytes)


_T = TypeVar("_T")


def _positional(cls: type[_T]) -> type[_T]:
    """Pickle ``cls`` as its constructor and its field values in order: half the bytes and time of the
    default pickling of a slotted dataclass (a state dict set slot by slot), paid on every task and reply."""
    values = operator.attrgetter(*(f.name for f in fields(cls)))  # type: ignore[arg-type]

    def __reduce__(self: Any) -> tuple[type, tuple[Any, ...]]:
        got = values(self)
        return cls, got if isinstance(got, tuple) else (got,)

    cls.__reduce__ = __reduce__  # type: ignore[method-assign,assignment]
    return cls


@_positional
@dataclass(frozen=True, slots=True)
class MapPayload:
    """A map's packed occupancy (8 cells a byte) and its static cost layer (zlib-compressed uint8 Nav2 costs,
    None for a binary map), sent only to a worker that does not hold it yet."""

    packed: bytes
    width: int
    height: int
    resolution: float | None
    origin: tuple[float, float, float] | None
    costs: bytes | None = None


@_positional
@dataclass(slots=True)
class Limits:
    """Bounds the worker applies to what it answers (0: no bound)."""

    max_waypoints: int = 0      # points per array of one answer (waypoints, grid_path)
    max_points: int = 0         # points of all the answers of one task together (a batch)
    max_render_pixels: int = 0  # pixels of a rendered image


@_positional
@dataclass(slots=True)
class Task:
    """Plan (or render) ``queries`` on one map. ``cache_key`` names the map in the worker's cache: the
    map id, or (principal, map id) with API keys, so tenants never share cache state."""

    seq: int
    op: Op
    cache_key: str
    queries: list[tuple[Any, Any]]
    options: dict[str, Any]
    deadline: float = 0.0  # time.monotonic() in the worker
    grid_path: bool = False
    scale: int | None = None
    limits: Limits = field(default_factory=Limits)
    map: MapPayload | None = None


@_positional
@dataclass(frozen=True, slots=True)
class Ok:
    """One answer; its bytes are the next byte message. The numbers are what metrics need."""

    run_time_ms: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    cache_hit: bool = False
    points: int = 0


@_positional
@dataclass(frozen=True, slots=True)
class Failed:
    """One query's error, in the planner's vocabulary (code, message, details) or a service code:
    ``timeout`` (the request deadline), ``cancelled`` (the client went away), ``internal`` (a bug),
    ``out_of_memory`` (the worker could not allocate what the request needed: 503 ``overloaded``)."""

    code: str
    message: str
    details: dict[str, Any] = field(default_factory=dict)


Item = Ok | Failed
#: ``Failed.code`` of a request the worker ran out of memory on
OUT_OF_MEMORY = "out_of_memory"


@_positional
@dataclass(slots=True)
class Reply:
    seq: int
    items: list[Item] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)  # lengths of the byte messages that follow (one per Ok)
    evicted: list[str] = field(default_factory=list)
    held: list[str] = field(default_factory=list)  # cache keys the task added beside its own (a patch's child)
    cache_bytes: int = 0
    need_map: bool = False

    @property
    def body_bytes(self) -> int:
        return sum(self.sizes)


#: A reply whose answers hold at most this many bytes goes as one pipe message, the answers after the pickled
#: ``Reply`` (one write, one read); a larger one as the ``Reply`` and then one message per answer, so the API
#: process can read the answers off its event loop.
INLINE_BYTES = 256 * 1024
_INLINE = b"I"  # first byte of an inline reply; a pickle starts with its protocol byte (0x80)


def reply_messages(reply: Reply, bodies: list[bytes]) -> list[bytes]:
    """The pipe messages that carry ``reply`` and its answers' bytes (read back by ``read_reply``)."""
    head = pickle.dumps(reply, pickle.HIGHEST_PROTOCOL)
    if reply.body_bytes > INLINE_BYTES:
        return [head, *bodies]
    return [b"".join((_INLINE, len(head).to_bytes(4, "little"), head, *bodies))]


def read_message(raw: bytes) -> tuple[Any, list[bytes] | None]:
    """A first pipe message: (the object, the answers' bytes when they came inline, else None: ``sizes``
    messages follow)."""
    if raw[:1] != _INLINE:
        return pickle.loads(raw), None
    view = memoryview(raw)
    end = 5 + int.from_bytes(view[1:5], "little")
    reply: Reply = pickle.loads(view[5:end])
    bodies = []
    for size in reply.sizes:
        bodies.append(bytes(view[end:end + size]))
        end += size
    return reply, bodies


@_positional
@dataclass(frozen=True, slots=True)
class Ready:
    pid: int


@_positional
@dataclass(slots=True)
class Status:
    """Sent by a worker between tasks, never inside a reply's messages: once a background build finished while
    it was idle (what it evicted to stay within its cache bound, which the build may have passed), or after a
    ``Forget`` (what it dropped, and what it evicted to stay within its bound). With the bytes it holds
    after, and the builds' counts for /metrics (the preprocessing keys of ``Ok.timings``, service/preprocess.py)."""

    evicted: list[str]
    cache_bytes: int
    counts: dict[str, float]


@_positional
@dataclass(frozen=True, slots=True)
class Forget:
    """To a worker: drop these cache keys (their map was deleted or expired); it answers with a ``Status``."""

    keys: list[str]


@dataclass(slots=True)
class Answer:
    """A reply with its byte messages, as the pool returns it: ``bodies[i]`` belongs to the i-th ``Ok``."""

    items: list[Item]
    bodies: list[bytes]

    def pairs(self) -> list[tuple[Item, bytes | None]]:
        out: list[tuple[Item, bytes | None]] = []
        it = iter(self.bodies)
        for item in self.items:
            out.append((item, next(it) if isinstance(item, Ok) else None))
        return out
