"""One pure-ASGI middleware for what every request needs: a request id, the body size limit, metrics,
and the last-resort 500 (logged with its traceback and the request id)."""

from __future__ import annotations

import json
import logging
import re
import time
import uuid
from collections.abc import Callable
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .errors import error_body
from .metrics import Metrics

log = logging.getLogger("service")
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


class _TooLarge(Exception):
    pass


class RouteTemplates:
    """Request path -> route template ("/v1/maps/{map_id}") for metric labels, from the OpenAPI paths
    (FastAPI's nested routers leave only the router-relative path in the scope)."""

    def __init__(self, get_paths: Callable[[], list[str]]) -> None:
        self._get_paths = get_paths
        self._patterns: list[tuple[re.Pattern[str], str]] | None = None

    def __call__(self, path: str) -> str:
        if self._patterns is None:
            self._patterns = [(re.compile("^" + re.sub(r"\\{[^/]+?\\}", "[^/]+", re.escape(t)) + "$"), t)
                              for t in self._get_paths()]
        for pattern, template in self._patterns:
            if pattern.match(path):
                return template
        return "unmatched"  # not the raw path: unknown URLs must not grow the label set


class ServiceMiddleware:
    def __init__(self, app: ASGIApp, *, metrics: Metrics, max_body_bytes: int, templates: RouteTemplates) -> None:
        self.app, self.metrics, self.max_body_bytes, self.templates = app, metrics, max_body_bytes, templates

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        headers = dict(scope.get("headers") or [])
        given = headers.get(b"x-request-id", b"").decode("latin-1")
        rid = given if _REQUEST_ID.match(given) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = rid
        status = {"code": 500, "sent": False}
        over = {"flag": False}
        limit = self.max_body_bytes

        async def send_wrapper(message: Message) -> None:
            if over["flag"]:
                return  # the app's answer to a cut-off body is replaced by our 413
            if message["type"] == "http.response.start":
                status["code"], status["sent"] = message["status"], True
                message.setdefault("headers", [])
                message["headers"] = list(message["headers"]) + [(b"x-request-id", rid.encode())]
            await send(message)

        received = 0

        async def receive_wrapper() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    over["flag"] = True
                    raise _TooLarge()
            return message

        async def reply(code: int, error: str, message: str, extra_headers: list[Any] = ()) -> None:
            status["code"] = code
            body = json.dumps(error_body(error, message, rid)).encode()
            await send({"type": "http.response.start", "status": code, "headers": [
                (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                (b"x-request-id", rid.encode()), *extra_headers]})
            await send({"type": "http.response.body", "body": body})

        try:
            declared = int(headers.get(b"content-length", b"0") or 0)
            if declared > limit:
                await reply(413, "payload_too_large", f"the request body has {declared} bytes, more than the "
                            f"limit max_upload_bytes={limit}")
            else:
                await self.app(scope, receive_wrapper, send_wrapper)
                if over["flag"]:
                    await reply(413, "payload_too_large", f"the request body is larger than the limit "
                                f"max_upload_bytes={limit}")
        except Exception as exc:
            if over["flag"] or isinstance(exc, _TooLarge):
                if not status["sent"]:
                    await reply(413, "payload_too_large", f"the request body is larger than the limit "
                                f"max_upload_bytes={limit}")
            else:
                log.exception("internal error in %s %s (request_id=%s)", scope.get("method"), scope.get("path"),
                              rid)
                if not status["sent"]:
                    await reply(500, "internal", f"internal server error; quote request_id {rid} when "
                                "reporting it")
        finally:
            template = self.templates(scope.get("path", ""))
            method = scope.get("method", "")
            self.metrics.requests.labels(template, method, str(status["code"])).inc()
            self.metrics.latency.labels(template, method).observe(time.perf_counter() - started)
