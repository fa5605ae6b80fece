"""The SDK's exceptions: one tree, keyed by the server's error ``code`` (and its HTTP status).

Catch at the level you care about::

    PlannerError                          every error the SDK raises (.code .status .message .request_id .details)
    ├── APIConnectionError                no answer: refused, reset, DNS, ... (after the retries)
    │   └── APITimeoutError               no answer in time (the client's own timeout)
    ├── InvalidResponseError              bad_response: an answer the SDK cannot use (not the API's shape,
    │                                     not a PNG, undecodable); response_too_large: over max_response_bytes
    └── APIStatusError                    the server answered with an error body ({"error": {...}})
        ├── BadRequestError               400 bad_request: not valid HTTP/1.1, or a repeated Authorization
        │   └── InvalidMapError               invalid_map: undecodable or empty map
        ├── UnauthorizedError             401 unauthorized: missing or wrong API key
        ├── NotFoundError                 404 not_found: no such route
        │   └── MapNotFoundError              map_not_found: unknown (or evicted) map_id
        ├── MethodNotAllowedError         405 method_not_allowed
        ├── RequestTimeoutError           408 request_timeout: the request body stopped arriving
        ├── PayloadTooLargeError          413 payload_too_large: bytes or pixels over the limits
        ├── UnsupportedMediaTypeError     415 unsupported_media_type
        ├── HeaderTooLargeError           431 header_too_large: request head over the byte or line limit
        ├── TooManyRequestsError          429 too_many_requests: a gateway's rate limit (retried)
        ├── ClientClosedRequestError      499 client_closed_request (logged by the server; rarely read)
        ├── UnprocessableEntityError      422
        │   ├── InvalidRequestError           validation_error: the request does not fit the schema
        │   └── PlanningError                 the query is well formed but cannot be planned:
        │       ├── StartOutsideMapError          start_outside_map
        │       ├── GoalOutsideMapError           goal_outside_map
        │       ├── StartOccupiedError            start_occupied
        │       ├── GoalOccupiedError             goal_occupied
        │       ├── NoPathError                   no_path
        │       └── BudgetExceededError           budget_exceeded
        └── ServerError                   5xx
            ├── InternalServerError           500 internal (quote .request_id when reporting it)
            ├── ServiceUnavailableError       503 (retried; worker_crashed, shutting_down, ...)
            │   ├── OverloadedError               overloaded: the backlog is full (Retry-After)
            │   ├── WorkerCrashedError            worker_crashed: the worker died; it was replaced
            │   ├── ShuttingDownError             shutting_down: the service is stopping
            │   └── StoreUnavailableError         store_unavailable: the shared map store is down
            └── GatewayTimeoutError           504
                └── PlanTimeoutError              timeout: the server's per-request deadline passed

A code the SDK does not know maps by its HTTP status to the class above (an unknown 4xx to
``APIStatusError``, an unknown 5xx to ``ServerError``); ``.code`` is always the server's own code.
Lower-level ``httpx`` errors are re-raised as these, chained (``raise ... from exc``).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "PlannerError", "APIConnectionError", "APITimeoutError", "InvalidResponseError", "APIStatusError",
    "BadRequestError", "InvalidMapError", "UnauthorizedError", "NotFoundError", "MapNotFoundError",
    "PayloadTooLargeError", "UnsupportedMediaTypeError", "UnprocessableEntityError", "InvalidRequestError",
    "PlanningError", "StartOutsideMapError", "GoalOutsideMapError", "StartOccupiedError", "GoalOccupiedError",
    "NoPathError", "BudgetExceededError", "ServerError", "InternalServerError", "ServiceUnavailableError",
    "OverloadedError", "StoreUnavailableError", "GatewayTimeoutError", "PlanTimeoutError",
    "MethodNotAllowedError", "RequestTimeoutError", "HeaderTooLargeError", "TooManyRequestsError",
    "ClientClosedRequestError", "WorkerCrashedError", "ShuttingDownError",
    "error_class", "error_from_body", "is_plan_timeout",
]


class PlannerError(Exception):
    """Root of the SDK's errors.

    ``code``: the server's error code (``no_path``, ...) or the SDK's own (``connection_error``,
    ``client_timeout``, ``validation_error`` for options refused before sending); ``status``: the HTTP status
    or None when there was no answer; ``message``: the server's message as is; ``request_id``: the server's
    request id (logs); ``details``: the other keys of the error body (``field``, ``value``, ...).
    """

    default_code = "error"

    def __init__(self, message: str, *, code: str | None = None, status: int | None = None,
                 request_id: str | None = None, details: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.code = code or self.default_code
        self.status = status
        self.request_id = request_id
        self.details: dict[str, Any] = dict(details or {})

    def __str__(self) -> str:
        where = f"{self.status} " if self.status is not None else ""
        return f"{self.message} [{where}{self.code}]"

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(code={self.code!r}, status={self.status!r}, message={self.message!r}, "
                f"request_id={self.request_id!r})")


class APIConnectionError(PlannerError):
    """The server could not be reached or dropped the connection (after the retries)."""

    default_code = "connection_error"


class APITimeoutError(APIConnectionError):
    """No answer within the client's timeout (``Planner(timeout=...)``). Not retried: the request may be
    running on the server; the server's own deadline gives ``PlanTimeoutError`` instead."""

    default_code = "client_timeout"


class InvalidResponseError(PlannerError):
    """The server answered, but with what the SDK cannot use: a body that is not the API's answer (a proxy's
    page, truncated or wrong-shaped JSON), not a PNG, an undecodable Content-Encoding (``bad_response``), or
    a body over ``max_response_bytes`` (``response_too_large``, not read). Not retried; ``status`` is the
    answer's."""

    default_code = "bad_response"


class APIStatusError(PlannerError):
    """The server answered with an error status and the one error shape."""

    default_code = "http_error"


class BadRequestError(APIStatusError):
    default_code = "bad_request"


class InvalidMapError(BadRequestError):
    default_code = "invalid_map"


class UnauthorizedError(APIStatusError):
    default_code = "unauthorized"


class NotFoundError(APIStatusError):
    default_code = "not_found"


class MapNotFoundError(NotFoundError):
    default_code = "map_not_found"


class MethodNotAllowedError(APIStatusError):
    default_code = "method_not_allowed"


class RequestTimeoutError(APIStatusError):
    default_code = "request_timeout"


class HeaderTooLargeError(APIStatusError):
    default_code = "header_too_large"


class TooManyRequestsError(APIStatusError):
    """429: the service sends none; a gateway in front of it that limits request rates does (retried, after
    its ``Retry-After``)."""

    default_code = "too_many_requests"


class ClientClosedRequestError(APIStatusError):
    default_code = "client_closed_request"


class PayloadTooLargeError(APIStatusError):
    default_code = "payload_too_large"


class UnsupportedMediaTypeError(APIStatusError):
    default_code = "unsupported_media_type"


class UnprocessableEntityError(APIStatusError):
    default_code = "unprocessable_entity"


class InvalidRequestError(UnprocessableEntityError):
    """``validation_error``: a field is missing, has the wrong type, or is out of range; ``details`` names it."""

    default_code = "validation_error"


class PlanningError(UnprocessableEntityError):
    """A well-formed query the planner cannot answer (bad start/goal, no path, budget)."""

    default_code = "planning_error"


class StartOutsideMapError(PlanningError):
    default_code = "start_outside_map"


class GoalOutsideMapError(PlanningError):
    default_code = "goal_outside_map"


class StartOccupiedError(PlanningError):
    default_code = "start_occupied"


class GoalOccupiedError(PlanningError):
    default_code = "goal_occupied"


class NoPathError(PlanningError):
    default_code = "no_path"


class BudgetExceededError(PlanningError):
    default_code = "budget_exceeded"


class ServerError(APIStatusError):
    default_code = "server_error"


class InternalServerError(ServerError):
    default_code = "internal"


class ServiceUnavailableError(ServerError):
    default_code = "unavailable"


class OverloadedError(ServiceUnavailableError):
    default_code = "overloaded"


class WorkerCrashedError(ServiceUnavailableError):
    default_code = "worker_crashed"


class ShuttingDownError(ServiceUnavailableError):
    default_code = "shutting_down"


class StoreUnavailableError(ServiceUnavailableError):
    default_code = "store_unavailable"


class GatewayTimeoutError(ServerError):
    default_code = "gateway_timeout"


class PlanTimeoutError(GatewayTimeoutError):
    default_code = "timeout"


_BY_CODE: dict[str, type[APIStatusError]] = {cls.default_code: cls for cls in (
    BadRequestError, InvalidMapError, UnauthorizedError, NotFoundError, MapNotFoundError, MethodNotAllowedError,
    RequestTimeoutError, PayloadTooLargeError, UnsupportedMediaTypeError, HeaderTooLargeError, TooManyRequestsError,
    ClientClosedRequestError, InvalidRequestError, StartOutsideMapError, GoalOutsideMapError, StartOccupiedError,
    GoalOccupiedError, NoPathError, BudgetExceededError, InternalServerError, OverloadedError, WorkerCrashedError,
    ShuttingDownError, StoreUnavailableError, PlanTimeoutError)}

# every status of the tree above, so a proxy's own answer of that status (no body, an HTML page) gets its class
_BY_STATUS: dict[int, type[APIStatusError]] = {
    400: BadRequestError, 401: UnauthorizedError, 404: NotFoundError, 405: MethodNotAllowedError,
    408: RequestTimeoutError, 413: PayloadTooLargeError, 415: UnsupportedMediaTypeError, 422: UnprocessableEntityError,
    429: TooManyRequestsError, 431: HeaderTooLargeError, 500: InternalServerError, 503: ServiceUnavailableError,
    504: GatewayTimeoutError}


def error_class(code: str | None, status: int | None) -> type[APIStatusError]:
    """The one mapping: the server's code first, then its HTTP status, then 4xx/5xx."""
    if code in _BY_CODE:
        return _BY_CODE[code]
    if status is None:  # a batch item's error carries no status of its own
        return APIStatusError
    if status in _BY_STATUS:
        return _BY_STATUS[status]
    return ServerError if status >= 500 else APIStatusError


def error_from_body(status: int | None, body: Any, *, request_id: str | None = None,
                    fallback_text: str = "", location: str | None = None) -> APIStatusError:
    """Build the exception for an error answer; ``body`` is the parsed JSON (or None when it was not JSON);
    ``location``: the answer's Location header (a redirect's target)."""
    err = body.get("error") if isinstance(body, dict) else None
    if isinstance(err, dict) and isinstance(err.get("code"), str):
        details = {k: v for k, v in err.items() if k not in ("code", "message", "request_id")}
        code = err["code"]
        message = str(err.get("message") or code)
        request_id = err.get("request_id") or request_id
    else:  # not our error shape (a proxy's HTML page, an empty body, ...)
        details = {}
        code = f"http_{status}"
        text = fallback_text.strip().replace("\n", " ")
        message = f"HTTP {status}" + (f": {text[:200]}" if text else "")
        if location and status is not None and 300 <= status < 400:
            # not followed: a POST would be resent as a GET, the API key could go to another host
            message += f" (a redirect to {location[:200]}; the SDK does not follow redirects: use that base URL)"
    cls = error_class(code, status)
    return cls(message, code=code, status=status, request_id=request_id, details=details)


def is_plan_timeout(body: Any) -> bool:
    """Whether an error body is the service's own ``timeout`` (its deadline passed while planning), as opposed
    to a gateway's 504, which has not our error shape."""
    err = body.get("error") if isinstance(body, dict) else None
    return isinstance(err, dict) and err.get("code") == PlanTimeoutError.default_code
