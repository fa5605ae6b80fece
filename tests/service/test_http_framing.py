"""HTTP framing and metric labels against a real ``fusion-planner serve`` over raw sockets on 127.0.0.1
(issue 11, items 7 and 9): Content-Length with Transfer-Encoding, request heads over the byte and line limits
that arrive in one segment, pipelined requests behind a refused one, repeated Authorization headers, and
thousands of made-up methods and paths that must not grow /metrics."""

from __future__ import annotations

import json
import random
import re
import socket
import time

import pytest
from service_testlib import run_server

from service.http import HeadCounter, HeadLimits, check_head

KEYS = {"Authorization": "Bearer key-a"}
ENV = {"FUSION_API_KEYS": "key-a,key-b", "FUSION_MAX_HEADER_BYTES": "16384", "FUSION_MAX_HEADERS": "100"}
HEALTH = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
LAST = b"Connection: close\r\n"  # in the last request of an exchange: the server closes after it


@pytest.fixture(scope="module", params=["httptools", "h11"])
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> str:
    """The same guarantees on both HTTP protocols (FUSION_HTTP_PROTOCOL; httptools is the default)."""
    env = {**ENV, "FUSION_HTTP_PROTOCOL": request.param}
    with run_server(tmp_path_factory.mktemp(f"framing-{request.param}"), workers=1, env=env) as (url, _):
        yield url


def exchange(url: str, *segments: bytes, pause_s: float = 0.0, limit_s: float = 5.0) -> tuple[bytes, bool]:
    """Send ``segments`` (each one ``sendall``; ``pause_s`` between them), then read until the server
    closes or ``limit_s`` passes: (everything it sent, whether it closed)."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=limit_s) as s:
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        for i, segment in enumerate(segments):
            if i and pause_s:
                time.sleep(pause_s)
            s.sendall(segment)
        data, end = b"", time.monotonic() + limit_s
        while time.monotonic() < end:
            try:
                chunk = s.recv(65536)
            except TimeoutError:
                return data, False
            except ConnectionResetError:
                return data, True
            if not chunk:
                return data, True
            data += chunk
        return data, False


def responses(data: bytes) -> list[tuple[int, dict[str, str], bytes]]:
    """The responses in ``data`` (each with a Content-Length), in order: (status, headers, body)."""
    out = []
    while data:
        head, sep, rest = data.partition(b"\r\n\r\n")
        assert sep, data[:300]
        lines = head.decode("latin-1").split("\r\n")
        headers = {k.lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:])}
        n = int(headers["content-length"])
        out.append((int(lines[0].split()[1]), headers, rest[:n]))
        data = rest[n:]
    return out


def refused(data: bytes, closed: bool, status: int, code: str) -> dict:
    """One answer only, ``status`` in the service's error shape, and the connection closed: the error."""
    answers = responses(data)
    assert closed, data[:300]
    assert [a[0] for a in answers] == [status], data[:500]
    _, headers, body = answers[0]
    assert headers["connection"] == "close" and headers["content-type"] == "application/json"
    error = json.loads(body)["error"]
    assert error["code"] == code and error["request_id"] == headers["x-request-id"], error
    return error


def test_content_length_with_chunked_is_refused_and_the_pipelined_request_never_runs(server: str) -> None:
    smuggled = (b"POST /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5\r\n"
                b"Transfer-Encoding: chunked\r\n\r\n0\r\n\r\n")
    data, closed = exchange(server, smuggled + HEALTH)
    error = refused(data, closed, 400, "bad_request")
    assert "Content-Length" in error["message"] and "Transfer-Encoding" in error["message"]
    assert error["field"] == "headers"
    # the same, behind a good request on one keep-alive connection: the good one is answered, then the refusal
    data, closed = exchange(server, HEALTH + smuggled + HEALTH)
    assert [a[0] for a in responses(data)] == [200, 400] and closed


@pytest.mark.parametrize("coding", [b"gzip, chunked", b"gzip", b"chunked, chunked", b"identity"])
def test_a_transfer_coding_other_than_chunked_is_refused(server: str, coding: bytes) -> None:
    """llhttp decoded the chunks of "gzip, chunked" and passed the gzip bytes on as the JSON body (a 422 that
    blamed the JSON); h11 refused it. Both refuse it now, and nothing pipelined behind it runs."""
    body = b"5\r\nhello\r\n0\r\n\r\n"
    data, closed = exchange(server, b"POST /v1/plan HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                            b"Transfer-Encoding: " + coding + b"\r\n\r\n" + body + HEALTH)
    assert [a[0] for a in responses(data)] == [400] and closed, data[:300]


@pytest.mark.parametrize("name, head", [
    ("60 KB header", b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 60_000 + b"\r\n\r\n"),
    ("100 KB URL", b"GET /healthz?" + b"q" * 100_000 + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"),
    ("10000 headers", b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      + b"".join(b"X-H%d: v\r\n" % i for i in range(10_000)) + b"\r\n"),
])
def test_a_large_head_in_one_segment_is_431(server: str, name: str, head: bytes) -> None:
    t0 = time.monotonic()
    data, closed = exchange(server, head + HEALTH)  # one sendall: the whole head arrives at once
    error = refused(data, closed, 431, "header_too_large")
    assert "max_header_bytes=16384" in error["message"] and error["limit"] == 16384, error
    assert time.monotonic() - t0 < 3.0, name
    assert responses(exchange(server, HEALTH[:-2] + LAST + b"\r\n")[0])[0][0] == 200  # and it serves on


def test_header_lines_are_capped_also_in_a_small_head(server: str) -> None:
    many = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"".join(b"X-%d: 1\r\n" % i for i in range(150)) + b"\r\n"
    assert len(many) < 16384  # under the byte limit: the line count alone refuses it
    error = refused(*exchange(server, many), 431, "header_too_large")
    assert "151 header lines" in error["message"] and "max_headers=100" in error["message"], error
    # pipelined behind a good request (h11 buffers it: checked when parsed, not when received)
    big = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"b" * 20_000 + b"\r\n\r\n"
    for second in (many, big):
        data, closed = exchange(server, HEALTH + second + HEALTH)
        assert [a[0] for a in responses(data)] == [200, 431] and closed
    # exactly max_headers=100 lines (Host, Connection and 98 more), and a 15 kB head: fine
    ok = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n" + b"".join(b"X-%d: 1\r\n" % i for i in range(98))
    assert responses(exchange(server, ok + LAST + b"\r\n")[0])[0][0] == 200
    ok = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n" + LAST + b"X-Pad: " + b"p" * 15_000 + b"\r\n\r\n"
    assert responses(exchange(server, ok)[0])[0][0] == 200


def test_a_head_in_pieces_is_counted_across_them(server: str) -> None:
    start = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: "
    data, closed = exchange(server, start, *[b"c" * 4000] * 6, pause_s=0.05)
    refused(data, closed, 431, "header_too_large")
    # a head whose end straddles two segments, then a body larger than the head limit: not a head error
    body = json.dumps({"map_id": "0" * 32, "start": [0, 0], "goal": [1, 1], "pad": "x" * 30_000}).encode()
    head = (b"POST /v1/plan HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer key-a\r\n"
            b"Content-Type: application/json\r\n" + LAST + b"Content-Length: %d\r\n\r" % len(body))
    data, _ = exchange(server, head, b"\n" + body, pause_s=0.05)
    answers = responses(data)
    assert answers[0][0] in (404, 422), data[:300]  # the route answered, not the head check


def test_malformed_requests_get_the_error_shape(server: str) -> None:
    error = refused(*exchange(server, b"GET /healthz HTTP/1.1\r\nHost: a\r\nBad Header\r\n\r\n"), 400,
                    "bad_request")
    assert "not valid HTTP/1.1" in error["message"]
    # a chunked body that breaks its framing while the app reads it: the same answer, and the service goes on
    broken = (b"POST /v1/plan HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer key-a\r\n"
              b"Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n2\r\n{\"\r\nzz\r\n")
    error = refused(*exchange(server, broken, b"x" * 10, pause_s=0.1), 400, "bad_request")
    assert "not valid HTTP/1.1" in error["message"]
    assert responses(exchange(server, HEALTH[:-2] + LAST + b"\r\n")[0])[0][0] == 200


def test_two_authorization_headers_are_refused(server: str) -> None:
    for keys in ((b"key-a", b"key-b"), (b"key-a", b"key-a"), (b"key-a", b"wrong")):
        head = (b"GET /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer %s\r\n"
                b"Authorization: Bearer %s\r\n" % keys + LAST + b"\r\n")
        data, _ = exchange(server, head)
        (status, headers, body), = responses(data)
        error = json.loads(body)["error"]
        assert status == 400 and error["code"] == "bad_request" and error["field"] == "authorization", body
        assert "Authorization" in error["message"]
    one = b"GET /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer key-a\r\n" + LAST + b"\r\n"
    assert responses(exchange(server, one)[0])[0][0] == 200


# methods llhttp knows (it refuses any other at the parser) that the service has no route for
LLHTTP_METHODS = (b"PROPFIND", b"PROPPATCH", b"MKCOL", b"COPY", b"MOVE", b"LOCK", b"UNLOCK", b"PURGE", b"REPORT",
                  b"SEARCH", b"LINK", b"UNLINK", b"SUBSCRIBE", b"NOTIFY", b"MKCALENDAR", b"BIND", b"REBIND")


def _method(protocol: str, n: int) -> bytes:
    return b"M%05d" % n if protocol == "h11" else LLHTTP_METHODS[n % len(LLHTTP_METHODS)]


def test_made_up_methods_and_paths_leave_metrics_small(server: str, request: pytest.FixtureRequest) -> None:
    """3000 requests with made-up methods (h11 takes any token; llhttp only the methods it knows, and refuses
    the others itself, below) and paths (401s, 404s and 405s, no key needed): /metrics keeps one label set
    per (route template, known method or "other", status), and stays a few tens of kB."""
    protocol = request.node.callspec.params["server"]
    if protocol == "httptools":  # a method llhttp does not know never reaches the app: 400, error shape
        error = refused(*exchange(server, b"M00001 /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"), 400,
                        "bad_request")
        assert "not valid HTTP/1.1" in error["message"]
    host, port = server.removeprefix("http://").split(":")
    sent = 0
    with socket.create_connection((host, int(port)), timeout=10) as s:
        for batch in range(30):  # 100 pipelined requests at a time on one keep-alive connection
            reqs = b"".join(b"%s /%s/%d HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
                            % (_method(protocol, batch * 100 + i), (b"v1/x", b"nowhere", b"healthz")[i % 3], i)
                            for i in range(100))
            s.sendall(reqs)
            sent += 100
            data = b""
            while data.count(b"HTTP/1.1 ") < 100:
                chunk = s.recv(65536)
                assert chunk, "the server closed the connection"
                data += chunk
    assert sent == 3000
    text = exchange(server, b"GET /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\n" + LAST + b"\r\n")[0]
    (_, _, metrics), = responses(text)
    label_sets = re.findall(rb'^fusion_http_requests_total\{(.*)\} ', metrics, re.M)
    methods = {m for ls in label_sets for m in re.findall(rb'method="([^"]*)"', ls)}
    assert methods <= {b"GET", b"HEAD", b"POST", b"PUT", b"PATCH", b"DELETE", b"OPTIONS", b"other"}, methods
    assert b"other" in methods
    assert len(label_sets) < 40, label_sets
    assert len(metrics) < 64_000, len(metrics)


def test_head_requests_are_answered_and_keep_a_pipeline_in_step(server: str) -> None:
    """A HEAD answer has no body: on httptools its head waited for a body write that never came, so HEAD got
    no answer and a GET pipelined behind it got the HEAD's place."""
    head = b"HEAD /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
    data, _ = exchange(server, head + HEALTH[:-2] + LAST + b"\r\n", limit_s=5.0)
    first, sep, rest = data.partition(b"\r\n\r\n")
    assert sep and first.startswith(b"HTTP/1.1 "), data[:300]
    status = int(first.split()[1])
    assert status in (200, 405), first  # h11 refuses HEAD on a GET route; either way, an answer at once
    answers = responses(rest)
    assert [a[0] for a in answers] == [200] and json.loads(answers[0][2])["status"] == "ok", rest[:300]


@pytest.mark.parametrize("head, status", [
    (b"GET /healthz HTTP/1.1\r\nHost: a\r\nHost: b\r\n\r\n", 400),  # which host is it for?
    (b"GET /healthz HTTP/1.1\r\n\r\n", 400),
    (b"GET /healthz HTTP/2.0\r\nHost: a\r\n\r\n", 400),
    (b"GET /healthz HTTP/1.0\r\n\r\n", 200),  # HTTP/1.0 needs no Host
])
def test_the_host_header_and_the_version_follow_rfc_9112(server: str, head: bytes, status: int) -> None:
    """h11 refused two Host headers, none, and HTTP/2.0 request lines; llhttp (httptools) let them through."""
    data, _ = exchange(server, head, limit_s=5.0)
    assert data.split(b"\r\n", 1)[0].split()[1] == str(status).encode(), data[:300]


def test_head_counter_and_check_head_in_process() -> None:
    limits = HeadLimits(max_bytes=100, max_headers=3)
    counter = HeadCounter(limits)
    assert counter.feed(b"GET / HTTP/1.1\r\nHost: a\r\n\r") is None and counter.feed(b"\n" + b"x" * 500) is None
    assert counter.seen == 0  # the head ended across the two pieces; the body is not counted
    assert counter.feed(b"a" * 60) is None and counter.feed(b"a" * 60).status == 431
    counter.reset()
    assert counter.feed(b"a" * 99 + b"\r\n\r\n").status == 431
    assert check_head(b"/", [(b"host", b"a")], limits) is None
    assert check_head(b"/", [(b"x", b"1")] * 4, limits).message.startswith("the request has 4 header lines")
    assert check_head(b"/" * 90, [(b"host", b"a")], limits).status == 431
    both = check_head(b"/", [(b"content-length", b"1"), (b"transfer-encoding", b"chunked")], limits)
    assert both.status == 400 and "Content-Length" in both.message
    gzip = check_head(b"/", [(b"host", b"a"), (b"transfer-encoding", b"gzip, chunked")], limits)
    assert gzip.status == 400 and "'gzip, chunked' is not supported" in gzip.message
    assert check_head(b"/", [(b"host", b"a"), (b"transfer-encoding", b" Chunked")], limits) is None


def test_head_counter_counts_exactly_the_head_however_it_is_cut() -> None:
    """2000 random cuts of a head followed by a body: a limit of the head's size passes it, one byte less
    refuses it, whichever piece the head's end (or part of it) falls in."""
    rng = random.Random(9)
    head = b"GET / HTTP/1.1\r\nHost: a\r\nX: " + b"y" * 50 + b"\r\n\r\n"
    message = head + b"z\r\n\r\n" * 20  # the body holds the terminator too: it must not be counted
    for _ in range(2000):
        cuts = sorted(rng.sample(range(1, len(message)), rng.randint(1, 6)))
        pieces = [message[i:j] for i, j in zip([0, *cuts], [*cuts, len(message)])]
        for limit, refused_at_some_point in ((len(head), False), (len(head) - 1, True)):
            counter, fed, answers = HeadCounter(HeadLimits(max_bytes=limit)), 0, []
            for piece in pieces:  # the protocol stops feeding once the head is complete
                answers.append(counter.feed(piece))
                fed += len(piece)
                if fed >= len(head) or answers[-1] is not None:
                    break
            assert any(a is not None and a.status == 431 for a in answers) is refused_at_some_point, cuts


def test_a_response_head_goes_out_with_its_body_in_one_write() -> None:
    from service.http import _OneWriteResponse

    class Recorder:
        def __init__(self) -> None:
            self.writes: list[bytes] = []
            self.closed = False

        def write(self, data: bytes) -> None:
            self.writes.append(data)

        def close(self) -> None:
            self.closed = True

        def is_closing(self) -> bool:
            return self.closed

    raw = Recorder()
    t = _OneWriteResponse(raw)  # type: ignore[arg-type]
    t.write(b"HTTP/1.1 100 Continue\r\n\r\n")  # at once: the client waits for it before sending its body
    assert raw.writes == [b"HTTP/1.1 100 Continue\r\n\r\n"]
    t.write(b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n")
    assert len(raw.writes) == 1  # the head waits for the body
    t.write(b"{}")
    assert raw.writes[1:] == [b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\n{}"]
    t.write(b"more")
    assert raw.writes[2:] == [b"more"] and not t.is_closing()
    raw2 = Recorder()
    t2 = _OneWriteResponse(raw2)  # type: ignore[arg-type]
    t2.write(b"HTTP/1.1 204 No Content\r\n\r\n")
    t2.close()  # a head with nothing after it still goes out before the close
    assert raw2.writes == [b"HTTP/1.1 204 No Content\r\n\r\n"] and raw2.closed


@pytest.mark.parametrize("target, route", [
    (b"http://127.0.0.1/healthz", "healthz"),
    (b"HTTP://127.0.0.1:9/healthz?verbose=1", "healthz"),  # the scheme is case-insensitive; the authority unused
    (b"http://127.0.0.1", "page"),  # an empty path is "/" (RFC 9112 3.2.2): the page
    (b"http://127.0.0.1?x=1", "page"),
])
def test_an_absolute_form_target_is_routed_by_its_path_on_both_protocols(server: str, target: bytes,
                                                                          route: str) -> None:
    """RFC 9112 3.2.2: a server must accept the absolute form (what a client sends to a proxy). h11 handed the
    whole URI to the router (a 404 for every route), and with an empty path llhttp's parse broke uvicorn's
    scope (a 400) (found in session 9)."""
    data, _ = exchange(server, b"GET " + target + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n" + LAST + b"\r\n")
    answers = responses(data)
    assert [a[0] for a in answers] == [200], data[:300]
    _, headers, body = answers[0]
    if route == "healthz":
        assert json.loads(body)["status"] == "ok"
    else:
        assert headers["content-type"].startswith("text/html") and b"<html" in body.lower(), data[:300]


@pytest.mark.parametrize("target", [b"/healthz/", b"/openapi.json/", b"/ui/static/app.js/"])
def test_a_trailing_slash_is_a_404_naming_the_route_not_a_redirect_to_the_host_header(server: str,
                                                                                      target: bytes) -> None:
    """Found in session 13 (noticed by the page audit): Starlette redirected a path with a trailing slash to
    an absolute URL built from the request's Host header (``Location: http://evil.example/healthz``, a 307
    that re-sends a POST's body). Now a 404 in the error shape naming the path without the slash."""
    for method in (b"GET", b"POST"):
        data, _ = exchange(server, method + b" " + target + b" HTTP/1.1\r\nHost: evil.example\r\n"
                           b"Content-Length: 0\r\n" + LAST + b"\r\n")
        (status, headers, body), = responses(data)
        assert status == 404 and "location" not in headers, data[:300]
        error = json.loads(body)["error"]
        assert error["code"] == "not_found" and f"without the trailing slash: {target.decode()[:-1]}" in \
            error["message"], error
