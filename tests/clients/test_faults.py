"""The SDK against real misbehaving servers on 127.0.0.1 (``rawserver``): whatever the server or the network
does, a call ends within its timeout and raises one of the SDK's exceptions with a message that says what
happened; never a raw Python or httpx error, a hang, an unbounded read or a silent wrong result."""

from __future__ import annotations

import asyncio
import tracemalloc
import zlib
from collections.abc import Callable
from typing import Any

import pytest

import clients
from clients import AsyncPlanner, Planner, RetryPolicy

from .rawserver import Conn, answer_each, elapsed, error_body, raw_server, response
from .support import plan_body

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


def test_an_answer_that_is_not_http_is_not_called_unreachable(run) -> None:
    """A bad status line is a connection error (retried as one), but the server was reached: the message said
    "cannot reach the server" (noticed by the session-12 SDK audit)."""
    with raw_server(answer_each(b"HTTP/1.1 2xx Fine\r\n\r\n")) as srv:
        _, out = run(srv.url, plan)
    assert type(out) is clients.APIConnectionError, repr(out)
    assert "not valid HTTP" in out.message and "cannot reach" not in out.message, out.message
    assert srv.connections == 3  # tried three times (two retries), as any connection error


def _stream(head: bytes, chunk: bytes, total: int, pause: float = 0.0) -> Callable[[Conn, bytes], None]:
    """Send ``head``, then ``chunk`` until ``total`` bytes (or the client goes), ``pause`` s apart."""
    def reply(conn: Conn, _: bytes) -> None:
        conn.send(head)
        sent = 0
        while sent < total and conn.send(chunk) and (not pause or conn.sleep(pause)):
            sent += len(chunk)
        conn.sleep(5)  # then nothing: the client must stop by itself
    return reply


MB = 2**20


def _gzip_bomb(mib: int) -> bytes:
    """A gzip stream of ``mib`` MiB of zeros, ~1 kB a MiB: one MiB compressed after a full flush gives the same
    bytes each time, so it is repeated (no trailer: nothing should read that far)."""
    c = zlib.compressobj(9, zlib.DEFLATED, 31)
    first = c.compress(b"\0" * MB) + c.flush(zlib.Z_FULL_FLUSH)
    again = c.compress(b"\0" * MB) + c.flush(zlib.Z_FULL_FLUSH)
    return first + again * (mib - 1)


GZIP_1GB = _gzip_bomb(1024)
HUGE = {
    # 500 MB announced (and sent): refused from the head, with the default limit
    "advertised": ({}, _stream(b"HTTP/1.1 200 OK\r\nContent-Length: 524288000\r\n\r\n", b" " * 65536, 500 * MB)),
    # no length, 64 MB in chunks: refused once 1 MiB is in
    "chunked": ({"max_response_bytes": MB}, _stream(
        b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n", b"10000\r\n" + b" " * 65536 + b"\r\n", 64 * MB)),
    # 1 MB of gzip inflating to 1 GiB: counted as it inflates
    "gzip": ({"max_response_bytes": MB}, lambda conn, _: conn.send(
        b"HTTP/1.1 200 OK\r\nContent-Encoding: gzip\r\nContent-Length: %d\r\n\r\n" % len(GZIP_1GB) + GZIP_1GB)),
}


@pytest.mark.parametrize("kind", HUGE)
def test_an_answer_over_the_size_limit_is_refused_not_read(run, kind: str) -> None:
    """An answer over ``max_response_bytes`` (default 256 MiB; a batch of the service's 1 000 000 points is
    about 70 MB) raises InvalidResponseError naming the limit, without holding more than about one chunk
    beyond it (httpx inflates a gzip answer a read, 64 KiB, at a time: up to ~64 MB for zeros, twice that
    while zlib grows its buffer)."""
    kwargs, reply = HUGE[kind]
    with raw_server(answer_each(reply)) as srv:
        tracemalloc.start()
        try:
            seconds, out = run(srv.url, plan, **kwargs)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    assert isinstance(out, clients.InvalidResponseError), repr(out)
    assert out.code == "response_too_large" and out.status == 200
    assert "max_response_bytes" in out.message, out.message
    assert seconds < 3, seconds
    assert peak < (160 * MB if kind == "gzip" else 16 * MB), peak


def test_a_huge_error_answer_is_read_only_as_far_as_its_message(run) -> None:
    """A 503 whose body is 200 MB (a misconfigured proxy): its first 64 KiB make the message, on each of the
    attempts, and the error is the 503's."""
    reply = _stream(b"HTTP/1.1 503 X\r\nContent-Length: 209715200\r\n\r\n<html>down", b" " * 65536, 200 * MB)
    with raw_server(answer_each(reply)) as srv:
        tracemalloc.start()
        try:
            seconds, out = run(srv.url, plan)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        connections = srv.connections
    assert type(out) is clients.ServiceUnavailableError and "<html>down" in out.message, repr(out)
    assert connections == 3  # retried twice (FAST), each connection closed after its first 64 KiB
    assert seconds < 3 and peak < 16 * MB, (seconds, peak)


def test_a_trickled_answer_ends_within_the_timeout(run) -> None:
    """The read timeout bounds the whole answer, not each read: a server that sends its 200 head and then a
    byte every 20 ms of a 10 kB body (200 s) is an APITimeoutError at the timeout (not retried: the plan may
    be running)."""
    reply = _stream(b"HTTP/1.1 200 OK\r\nContent-Length: 10000\r\n\r\n", b" ", 10_000, pause=0.02)
    with raw_server(answer_each(reply)) as srv:
        seconds, out = run(srv.url, plan, timeout=1.0)
        connections = srv.connections
    assert type(out) is clients.APITimeoutError, repr(out)
    assert "1.0 s" in out.message and "answer" in out.message, out.message
    assert 0.9 < seconds < 1.6, seconds
    assert connections == 1


READY = response(200, {"status": "ready", "workers": 1, "workers_ready": 1})


def test_wait_ready_ends_at_its_own_timeout(run) -> None:
    """``wait_ready(timeout=0.5)`` against a server that accepts and never answers ends at 0.5 s, not at the
    client's read timeout (5 s here, 60 s by default)."""
    with raw_server(lambda conn: conn.read_request() and conn.sleep(10)) as srv:
        seconds, out = run(srv.url, lambda p: p.wait_ready(timeout=0.5, interval=0.05))
    assert type(out) is clients.APITimeoutError and "not ready within 0.5 s" in out.message, repr(out)
    assert seconds < 1.2, seconds


@pytest.mark.parametrize("status", [502, 503, 504])
def test_wait_ready_waits_through_a_gateways_errors(run, status: int) -> None:
    """Behind a load balancer, ``/readyz`` answers the balancer's own 502/503/504 page until the service is
    up: wait_ready keeps polling (a 404, a wrong URL, is raised at once)."""
    answers = iter([response(status, "<html>upstream down</html>", {"Content-Type": "text/html"})] * 3)
    with raw_server(answer_each(lambda conn, _: conn.send(next(answers, READY)))) as srv:
        _, out = run(srv.url, lambda p: p.wait_ready(timeout=3, interval=0.01))
    assert isinstance(out, clients.Readiness) and out.status == "ready", repr(out)
    with raw_server(answer_each(response(404, error_body("not_found")))) as srv:
        seconds, out = run(srv.url, lambda p: p.wait_ready(timeout=3, interval=0.01))
    assert type(out) is clients.NotFoundError and seconds < 0.5, (seconds, out)


def test_async_calls_cancelled_in_crowds_leave_the_pool_usable() -> None:
    """``asyncio.wait_for`` around AsyncPlanner calls, 120 at once (more than the pool's 100 connections),
    four times over, against a server that never answers them: the next call still gets a connection.
    (httpcore 1.0.9 keeps a pool slot for good when a request is cancelled while it waits for a connection,
    encode/httpcore#1093: 100 such slots and every call failed with PoolTimeout.)"""
    def reply(conn: Conn, head: bytes) -> None:
        if b"/healthz" in head.split(b"\r\n")[0]:
            conn.send(response(200, {"status": "ok"}))
        else:
            conn.sleep(5)

    async def go(url: str) -> Any:
        async with AsyncPlanner(url, timeout=2.0, retry=FAST) as planner:
            for _ in range(4):
                calls = [asyncio.wait_for(planner.get_map(MAP_ID), 0.3) for _ in range(120)]
                outcomes = await asyncio.gather(*calls, return_exceptions=True)
                assert all(isinstance(o, asyncio.TimeoutError) for o in outcomes)
            return await asyncio.wait_for(planner.health(), 3)

    with raw_server(answer_each(reply)) as srv:
        seconds, out = elapsed(lambda: asyncio.run(go(srv.url)))
    assert isinstance(out, clients.Health), repr(out)
    assert seconds < 6, seconds


@pytest.mark.parametrize("indices", [[0, 2], [0, 1, 1], [0, 1, 2, 3], [1, 2, 3]])
def test_a_batch_answer_without_one_item_per_query_is_refused(run, indices: list[int]) -> None:
    """``items[i]`` is pair i's answer: a batch answer whose indices are not exactly 0..n-1 (a missing, a
    repeated, an extra item) raises InvalidResponseError instead of handing a result to the wrong pair."""
    item = {"result": None, "error": {"code": "no_path", "message": "no path"}}
    body = {"map_id": MAP_ID, "items": [{"index": i, **item} for i in indices], "succeeded": 0,
            "failed": len(indices)}
    with raw_server(answer_each(response(200, body))) as srv:
        _, out = run(srv.url, lambda p: p.plan_batch(MAP_ID, [((1, 2), (3, 4))] * 3))
    assert type(out) is clients.InvalidResponseError and "3 queries" in out.message, repr(out)


@pytest.mark.parametrize("change", [{"waypoints": []}, {"key_nodes": []}, {"headings": [0.0, 1.0]}],
                         ids=["no-waypoints", "no-key-nodes", "headings-short"])
def test_a_plan_answer_without_a_path_is_refused(run, change: dict[str, Any]) -> None:
    """A 200 plan must hold a path: no waypoints, no key nodes, or not one heading per waypoint is
    InvalidResponseError (noticed by the session-12 SDK audit: an empty path came back as a PlanResult)."""
    body = {**plan_body(MAP_ID, [1, 2], [3, 4]), **change}
    with raw_server(answer_each(response(200, body))) as srv:
        _, out = run(srv.url, lambda p: p.plan(MAP_ID, (1, 2), (3, 4)))
    assert type(out) is clients.InvalidResponseError and "does not fit PlanResponse" in out.message, repr(out)
    with raw_server(answer_each(response(200, plan_body(MAP_ID, [1, 2], [3, 4])))) as srv:
        _, out = run(srv.url, lambda p: p.plan(MAP_ID, (1, 2), (3, 4)))
    assert len(out.waypoints) == 3, repr(out)


def test_the_cli_says_a_bad_answer_is_the_servers_failure(capsys: pytest.CaptureFixture) -> None:
    """A proxy's HTML page where the answer should be: exit 1 (the server failed), one line, not 2 (the
    request was refused)."""
    from clients import cli

    with raw_server(answer_each(response(200, "<html>\nportal\n</html>", {"Content-Type": "text/html"}))) as srv:
        code = cli.main(["validate", "--url", srv.url, MAP_ID, "--path", "1,2;3,4"])
    err = capsys.readouterr().err
    assert code == 1, (code, err)
    assert err.count("\n") == 1 and err.startswith("error: ") and "does not fit" in err, err
