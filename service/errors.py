"""One error shape everywhere: ``{"error": {"code", "message", "request_id", ...details}}``.

``PLANNER_ERRORS`` is the one table from planner exception codes to (HTTP status, error code).
"""

from __future__ import annotations

import logging
import math
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

log = logging.getLogger("service")

PLANNER_ERRORS: dict[str, tuple[int, str]] = {
    "invalid_map": (400, "invalid_map"),
    "invalid_argument": (422, "validation_error"),
    "start_outside_map": (422, "start_outside_map"),
    "goal_outside_map": (422, "goal_outside_map"),
    "start_occupied": (422, "start_occupied"),
    "goal_occupied": (422, "goal_occupied"),
    "no_path": (422, "no_path"),
    "budget_exceeded": (422, "budget_exceeded"),
}

# Starlette's own HTTP errors (unknown route, wrong method, ...) get a code too.
_HTTP_CODES = {400: "bad_request", 401: "unauthorized", 404: "not_found", 405: "method_not_allowed",
               408: "request_timeout", 413: "payload_too_large", 415: "unsupported_media_type"}


class ApiError(Exception):
    """An error the service answers with as is."""

    def __init__(self, status: int, code: str, message: str, *, headers: dict[str, str] | None = None,
                 **details: Any) -> None:
        super().__init__(message)
        self.status, self.code, self.message, self.headers, self.details = status, code, message, headers, details


def from_planner(code: str, message: str, details: dict[str, Any]) -> ApiError:
    status, api_code = PLANNER_ERRORS.get(code, (500, "internal"))
    return ApiError(status, api_code, message, **_jsonable(details))


def error_body(code: str, message: str, request_id: str | None, **details: Any) -> dict[str, Any]:
    return {"error": {"code": code, "message": message, "request_id": request_id, **details}}


def request_id(request: Request) -> str | None:
    return getattr(request.state, "request_id", None)


def error_response(request: Request, err: ApiError) -> JSONResponse:
    return JSONResponse(error_body(err.code, err.message, request_id(request), **err.details),
                        status_code=err.status, headers=err.headers)


def validation_message(errors: list[dict[str, Any]]) -> str:
    """'body.start: Tuple should have at most 2 items (got [1, 2, 3])' for the first error."""
    first = errors[0]
    loc = ".".join(str(p) for p in first.get("loc", ())) or "request"
    msg = f"{loc}: {first.get('msg', 'invalid')}"
    if "input" in first and first.get("type") != "missing":
        msg += f" (got {_short(first['input'])})"
    return msg + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else "")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def install(app: FastAPI) -> None:
    """Exception handlers for the service's, the planner's and FastAPI's own errors."""
    from planner import PlannerError

    from .store import StoreUnavailable

    @app.exception_handler(ApiError)
    async def _api(request: Request, exc: ApiError) -> JSONResponse:
        return error_response(request, exc)

    @app.exception_handler(PlannerError)
    async def _planner(request: Request, exc: PlannerError) -> JSONResponse:
        return error_response(request, from_planner(exc.code, exc.message, _jsonable(exc.details)))

    @app.exception_handler(StoreUnavailable)
    async def _store(request: Request, exc: StoreUnavailable) -> JSONResponse:
        return error_response(request, ApiError(503, "store_unavailable", f"{exc}; maps this replica already "
                                                "holds can still be planned on", headers={"Retry-After": "1"}))

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
                  for e in exc.errors()]
        field = ".".join(str(p) for p in errors[0]["loc"] if p != "body") if errors else None
        return error_response(request, ApiError(422, "validation_error", validation_message(list(exc.errors())),
                                                field=field or None, errors=errors))

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _HTTP_CODES.get(exc.status_code, "http_error")
        message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404:
            message = f"no route {request.method} {sent_path(request)}"
        elif exc.status_code == 405:
            message = f"method {request.method} not allowed on {sent_path(request)}"
        return error_response(request, ApiError(exc.status_code, code, message, headers=exc.headers))


def sent_path(request: Request) -> str:
    """The path as the client sent it (``request.url.path`` reads ``//v1/maps`` as host ``v1``, path ``/maps``),
    shortened for the message."""
    raw = request.scope.get("raw_path")
    path = raw.decode("latin-1") if isinstance(raw, bytes) else request.scope.get("path", "")
    return path if len(path) <= 200 else path[:197] + "..."


def _jsonable(details: dict[str, Any]) -> dict[str, Any]:
    """Details as strict JSON: NaN and infinities (not JSON) and other objects become their repr."""
    def one(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return repr(v)
        if isinstance(v, (list, tuple)):
            return [one(x) for x in v]
        return v if isinstance(v, (str, int, float, bool, type(None))) else repr(v)

    return {k: one(v) for k, v in details.items()}
