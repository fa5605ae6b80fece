"""Retries: exponential backoff with jitter on connection errors, 502, 503 (honouring Retry-After) and a gateway's
504 only; never the service's own ``timeout`` 504 (the plan would run out of time again)."""

from __future__ import annotations

import time

import httpx
import pytest

from clients import APIConnectionError, APITimeoutError, OverloadedError, PlanTimeoutError, RetryPolicy, errors
from clients._base import parse_retry_after

from .support import FakeServer, SyncOrAsync, error

MAP_ID = "0123456789abcdef0123456789abcdef"


@pytest.fixture(autouse=True)
def _known_map(fake: FakeServer) -> None:
    fake.maps[MAP_ID] = b"x"


def test_503_with_retry_after_then_success(kind: str, fake: FakeServer) -> None:
    client = SyncOrAsync.make(kind, fake)  # FAST_RETRY backoffs, but Retry-After wins
    fake.queue("POST", "/v1/plan", error(503, "overloaded", "backlog full", headers={"Retry-After": "1"}))
    t = time.monotonic()
    result = client.plan(MAP_ID, (1, 2), (3, 4))
    waited = time.monotonic() - t
    client.close()
    assert result.path_length == 10.0
    assert fake.count("POST", "/v1/plan") == 2
    assert 1.0 <= waited < 1.5, waited
    ids = {r.headers["x-request-id"] for r in fake.calls}
    assert len(ids) == 1  # a retry is the same call: the same request id


GATEWAY_504 = [  # what nginx and other proxies answer when an upstream is too slow: not our error shape
    lambda: httpx.Response(504, text="<html><head><title>504 Gateway Time-out</title></head></html>",
                           headers={"Content-Type": "text/html"}),
    lambda: httpx.Response(504),
    lambda: httpx.Response(504, json={"message": "Endpoint request timed out"}),
    lambda: error(504, "gateway_timeout", "upstream did not answer"),
]


@pytest.mark.parametrize("make", GATEWAY_504, ids=["html", "empty", "foreign-json", "other-code"])
def test_gateway_504_is_retried(client: SyncOrAsync, fake: FakeServer, make) -> None:
    fake.queue("POST", "/v1/plan", make(), make())
    assert client.plan(MAP_ID, (1, 2), (3, 4)).map_id == MAP_ID
    assert fake.count("POST", "/v1/plan") == 3


def test_our_timeout_504_is_not_retried(client: SyncOrAsync, fake: FakeServer) -> None:
    fake.queue("POST", "/v1/plan", *[error(504, "timeout", "deadline passed (request_timeout_s=30)")] * 3)
    with pytest.raises(PlanTimeoutError, match="deadline passed") as info:
        client.plan(MAP_ID, (1, 2), (3, 4))
    assert info.value.status == 504 and info.value.code == "timeout"
    assert fake.count("POST", "/v1/plan") == 1


def test_gateway_504_then_our_timeout_stops_retrying(client: SyncOrAsync, fake: FakeServer) -> None:
    fake.queue("POST", "/v1/plan", httpx.Response(504, text="Gateway Time-out"), error(504, "timeout"))
    with pytest.raises(PlanTimeoutError):
        client.plan(MAP_ID, (1, 2), (3, 4))
    assert fake.count("POST", "/v1/plan") == 2


@pytest.mark.parametrize("make", [lambda: httpx.Response(502, text="<html>502 Bad Gateway</html>"),
                                  lambda: error(503, "worker_crashed", "a worker died")],
                         ids=["502-html", "503-json"])
def test_502_and_503_are_retried(client: SyncOrAsync, fake: FakeServer, make) -> None:
    fake.queue("POST", "/v1/plan", make(), make())
    assert client.plan(MAP_ID, (1, 2), (3, 4)).map_id == MAP_ID
    assert fake.count("POST", "/v1/plan") == 3


def test_502_gives_up_after_max_retries(client: SyncOrAsync, fake: FakeServer) -> None:
    fake.queue("POST", "/v1/plan", *[httpx.Response(502, text="Bad Gateway")] * 4)
    with pytest.raises(errors.ServerError) as info:
        client.plan(MAP_ID, (1, 2), (3, 4))
    assert info.value.status == 502 and info.value.code == "http_502"
    assert fake.count("POST", "/v1/plan") == 3


def test_retry_policy_tells_the_504s_apart() -> None:
    policy = RetryPolicy()
    assert policy.retry_status(504, None) and policy.retry_status(504, {"error": {"code": "gateway_timeout"}})
    assert not policy.retry_status(504, {"error": {"code": "timeout", "message": "deadline"}})
    assert policy.retry_status(502) and policy.retry_status(503, {"error": {"code": "timeout"}})
    assert policy.retry_status(429)
    assert not any(policy.retry_status(s) for s in (400, 404, 422, 500, 501))


GATEWAY_429 = [  # a rate-limiting gateway (nginx limit_req, an API gateway): the service sends no 429
    lambda: httpx.Response(429, text="<html><head><title>429 Too Many Requests</title></head></html>",
                           headers={"Content-Type": "text/html", "Retry-After": "1"}),
    lambda: httpx.Response(429, json={"message": "Too Many Requests"}),
]


@pytest.mark.parametrize("make", GATEWAY_429, ids=["html-retry-after", "foreign-json"])
def test_a_gateways_429_is_retried_after_its_retry_after(kind: str, fake: FakeServer, make) -> None:
    """Noticed by the session-12 SDK audit: a 429 was raised at once as a bare APIStatusError, where every
    client of a rate limit waits its Retry-After and tries again."""
    client = SyncOrAsync.make(kind, fake)
    fake.queue("POST", "/v1/plan", make())
    t = time.monotonic()
    assert client.plan(MAP_ID, (1, 2), (3, 4)).map_id == MAP_ID
    waited = time.monotonic() - t
    client.close()
    assert fake.count("POST", "/v1/plan") == 2
    if "Retry-After" in make().headers:
        assert 1.0 <= waited < 1.5, waited


def test_429_gives_up_as_too_many_requests(client: SyncOrAsync, fake: FakeServer) -> None:
    fake.queue("POST", "/v1/plan", *[httpx.Response(429, headers={"Retry-After": "0"})] * 3)
    with pytest.raises(errors.TooManyRequestsError) as info:
        client.plan(MAP_ID, (1, 2), (3, 4))
    assert info.value.status == 429 and info.value.code == "http_429"  # a proxy's answer without our error shape
    assert fake.count("POST", "/v1/plan") == 3


def test_503_gives_up_after_max_retries(client: SyncOrAsync, fake: FakeServer) -> None:
    fake.queue("POST", "/v1/plan", *[error(503, "overloaded", "backlog full", headers={"Retry-After": "0"})] * 5)
    with pytest.raises(OverloadedError, match="backlog full"):
        client.plan(MAP_ID, (1, 2), (3, 4))
    assert fake.count("POST", "/v1/plan") == 3  # 1 + max_retries=2


@pytest.mark.parametrize(("status", "code"), [(400, "invalid_map"), (404, "map_not_found"),
                                              (413, "payload_too_large"), (422, "no_path"), (401, "unauthorized"),
                                              (500, "internal")])
def test_no_retry_on_4xx_and_500(client: SyncOrAsync, fake: FakeServer, status: int, code: str) -> None:
    fake.queue("POST", "/v1/plan", *[error(status, code)] * 3)
    with pytest.raises(errors.APIStatusError):
        client.plan(MAP_ID, (1, 2), (3, 4))
    assert fake.count("POST", "/v1/plan") == 1


def test_connection_error_retried_then_success(client: SyncOrAsync, fake: FakeServer) -> None:
    req = httpx.Request("POST", "http://planner.test/v1/plan")
    fake.queue("POST", "/v1/plan", httpx.ConnectError("refused", request=req),
               httpx.RemoteProtocolError("server closed the connection", request=req))
    assert client.plan(MAP_ID, (1, 2), (3, 4)).map_id == MAP_ID
    assert fake.count("POST", "/v1/plan") == 3


def test_connection_error_retried_then_raised_chained(client: SyncOrAsync, fake: FakeServer) -> None:
    req = httpx.Request("POST", "http://planner.test/v1/plan")
    fake.queue("POST", "/v1/plan", *[httpx.ConnectError("connection refused", request=req)] * 3)
    with pytest.raises(APIConnectionError) as info:
        client.plan(MAP_ID, (1, 2), (3, 4))
    exc = info.value
    assert type(exc) is APIConnectionError and exc.status is None and exc.code == "connection_error"
    assert isinstance(exc.__cause__, httpx.ConnectError)
    assert "after 3 attempts" in exc.message and "connection refused" in exc.message
    assert fake.count("POST", "/v1/plan") == 3


def test_read_timeout_is_not_retried(client: SyncOrAsync, fake: FakeServer) -> None:
    req = httpx.Request("POST", "http://planner.test/v1/plan")
    fake.queue("POST", "/v1/plan", httpx.ReadTimeout("timed out", request=req))
    with pytest.raises(APITimeoutError) as info:
        client.plan(MAP_ID, (1, 2), (3, 4))
    assert isinstance(info.value.__cause__, httpx.ReadTimeout) and isinstance(info.value, APIConnectionError)
    assert fake.count("POST", "/v1/plan") == 1


def test_max_retries_zero(kind: str, fake: FakeServer) -> None:
    client = SyncOrAsync.make(kind, fake, retry=None, max_retries=0)
    fake.queue("POST", "/v1/plan", error(503, "overloaded", headers={"Retry-After": "0"}))
    with pytest.raises(OverloadedError):
        client.plan(MAP_ID, (1, 2), (3, 4))
    client.close()
    assert fake.count("POST", "/v1/plan") == 1


def test_backoff_grows_with_jitter_and_honours_retry_after() -> None:
    policy = RetryPolicy(initial_backoff=0.5, max_backoff=4.0, max_retry_after=30)
    for attempt, base in [(0, 0.5), (1, 1.0), (2, 2.0), (3, 4.0), (6, 4.0)]:
        delays = {policy.delay(attempt) for _ in range(50)}
        assert all(base / 2 <= d <= base for d in delays) and len(delays) > 1
    assert 3.0 <= policy.delay(0, retry_after=3.0) <= 3.3
    assert policy.delay(0, retry_after=3600) <= 0.5  # an absurd Retry-After falls back to the backoff
    assert parse_retry_after("2") == 2.0 and parse_retry_after(None) is None and parse_retry_after("soon") is None
    assert 0 <= parse_retry_after("Wed, 21 Oct 2015 07:28:00 GMT") < 1  # a date in the past: now


def test_default_policy() -> None:
    from clients import DEFAULT_MAX_RETRIES, DEFAULT_TIMEOUT, Planner

    p = Planner("http://127.0.0.1:9")
    assert p.retry.max_retries == DEFAULT_MAX_RETRIES == 2
    assert p._client.timeout == DEFAULT_TIMEOUT and DEFAULT_TIMEOUT.read > 30
    p.close()
