"""Map decoding (unzipping, the YAML, image decoding, thresholding) on its own few threads.

Not on the event loop, and not on the default thread pool (``asyncio.to_thread``) that every other request
shares: a flood of uploads waits here, a bounded number of them, and the rest get 503 ``overloaded`` at once,
while health checks and plans go on.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from .errors import ApiError

T = TypeVar("T")


class MapDecoder:
    """``threads`` decoding threads; at most ``threads + backlog`` jobs running or waiting."""

    def __init__(self, threads: int, backlog: int, *, retry_after_s: int) -> None:
        self.threads, self.backlog, self.retry_after_s = threads, backlog, retry_after_s
        self._executor = ThreadPoolExecutor(threads, thread_name_prefix="fusion-map-decode")
        # released when a job ends or is cancelled before it started, not when its awaiting request goes away
        self._slots = threading.BoundedSemaphore(threads + backlog)

    async def run(self, fn: Callable[..., T], *args: object) -> T:
        if not self._slots.acquire(blocking=False):
            raise self._overloaded()
        try:
            future = self._executor.submit(fn, *args)
        except RuntimeError:  # shut down: the app is stopping
            self._slots.release()
            raise self._overloaded() from None
        future.add_done_callback(lambda _: self._slots.release())
        return await asyncio.wrap_future(future)

    def _overloaded(self) -> ApiError:
        return ApiError(503, "overloaded", f"{self.threads + self.backlog} map uploads are already being decoded "
                        f"or waiting (map_decode_threads={self.threads}, map_decode_backlog={self.backlog}): "
                        f"retry after {self.retry_after_s} s", headers={"Retry-After": str(self.retry_after_s)},
                        limit=self.threads + self.backlog)

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)
