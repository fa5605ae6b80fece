"""The SDK against real misbehaving servers on 127.0.0.1 (``rawserver``): whatever the server or the network
does, a call ends within its timeout and raises one of the SDK's exceptions with a message that says what
happened; never a raw Python or httpx error, a hang, an unbounded read or a silent wrong result."""

from __future__ import annotations

import asyncio
import time
import tracemalloc
import zlib
from collections.abc import Callable
from typing import Any

import pytest

import clients
from clients import AsyncPlanner, Planner, RetryPolicy

from .rawserver import Conn, answer_each, elapsed, error_body, raw_server, response

MAP_ID = "0123456789abcdef0123456789abcdef"
FAST = RetryPolicy(max_retries=2, initial_backoff=0.001, max_backoff=0.002)
DEEP = b"[" * 100_000 + b"]" * 100_000  # nested past any JSON parser's recursion limit


Call = Callable[[Any], Any]


@pytest.fixture(params=["sync", "async"])
def run(request: pytest.FixtureRequest) -> Callable[..., tuple[float, Any]]:
    """``run(url, fn, **planner_kwargs)``: ``fn(planner)`` on a new Planner or AsyncPlanner (awaited, in one
    event loop with the client, which is closed after), as (seconds, what it returned or raised)."""

    def go(url: str, fn: Call, **kwargs: Any) -> tuple[float, Any]:
        kwargs.setdefault("retry", FAST)
        kwargs.setdefault("timeout", 5.0)
        if request.param == "sync":
            def once() -> Any:
                with Planner(url, **kwargs) as planner:
                    return fn(planner)
            return elapsed(once)

        async def once_async() -> Any:
            async with AsyncPlanner(url, **kwargs) as planner:
                return await fn(planner)
        return elapsed(lambda: asyncio.run(once_async()))
    return go


def plan(planner: Any) -> Any:
    return planner.plan(MAP_ID, (1, 2), (3, 4))


@pytest.mark.parametrize("status", [422, 500, 503, 504])
def test_an_error_body_nested_too_deep_is_an_error_not_a_recursion_error(run, status: int) -> None:
    with raw_server(answer_each(response(status, DEEP, {"Content-Type": "application/json"}))) as srv:
        _, out = run(srv.url, plan)
    assert isinstance(out, clients.APIStatusError), repr(out)
    assert out.status == status and out.code == f"http_{status}"


@pytest.mark.parametrize("status, cls", [(405, clients.MethodNotAllowedError), (408, clients.RequestTimeoutError),
                                         (431, clients.HeaderTooLargeError), (404, clients.NotFoundError)])
def test_a_status_without_the_error_shape_maps_to_its_class(run, status: int, cls: type) -> None:
    """A proxy's own 405/408/431 (no body, or an HTML page) is the class of that status, as the error tree
    says for a code the SDK does not know."""
    with raw_server(answer_each(response(status, "<html>refused</html>", {"Content-Type": "text/html"}))) as srv:
        _, out = run(srv.url, plan)
    assert type(out) is cls and out.status == status and "refused" in out.message, repr(out)


def test_a_redirect_says_where_it_points(run) -> None:
    """The SDK does not follow redirects (a POST would become a GET, a key could go to another host): the
    error names the status and the Location to use instead."""
    with raw_server(answer_each(response(301, "", {"Location": "https://planner.example/v1/plan"}))) as srv:
        _, out = run(srv.url, plan)
    assert type(out) is clients.APIStatusError and out.status == 301, repr(out)
    assert "https://planner.example/v1/plan" in out.message and "redirect" in out.message
