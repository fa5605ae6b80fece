"""The compose topology without Docker: deploy/nginx.conf rendered for local ports in front of two real
``fusion-planner serve`` replicas sharing one real ``redis-server``, loaded with wrk through nginx, all on
127.0.0.1 and bounded in time. (The throughput of 1 vs 2 replicas is measured by bench/lb.py: on a shared
2-core machine only that both replicas serve, and serve without errors, is a robust assertion.)"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from bench import _wrk
from deploy import local
from tests.servers import RedisServer, run_server

CONNECTIONS = 4
CLIENT_CLOSED = 499  # nginx's status for a request whose client went away: wrk closing at its end


@dataclass
class Stack:
    lb: local.Nginx
    replicas: dict[str, subprocess.Popen]  # "127.0.0.1:PORT" -> the replica's process
    script: Path


@pytest.fixture
def stack(tmp_path: Path, movingai: Path) -> Iterator[Stack]:
    for tool in ("wrk",):
        if not shutil.which(tool):
            pytest.skip(f"{tool} is not installed (.ci/run installs Debian's {tool})")
    if not local.nginx_binary():
        pytest.skip("nginx is not installed (.ci/run installs Debian's nginx-light)")
    redis = RedisServer(tmp_path)
    redis.start()
    try:
        with contextlib.ExitStack() as stack:
            env = {"FUSION_REDIS_URL": redis.url}
            urls = [stack.enter_context(run_server(tmp_path, workers=1, env=env)) for _ in range(2)]
            replicas = {url.removeprefix("http://"): proc for url, proc in urls}
            lb = stack.enter_context(local.nginx(list(replicas), _wrk.free_port()))
            with httpx.Client(base_url=lb.url, timeout=60) as c:
                r = c.post("/v1/maps", files={"file": ("AR0500SR.map", (movingai / "AR0500SR.map").read_bytes())})
                assert r.status_code in (200, 201), r.text
                map_id = r.json()["map_id"]
            bodies = [{"map_id": map_id, "start": s, "goal": g} for s, g in _wrk.scen_queries(movingai, "AR0500SR")]
            script = tmp_path / "plan.lua"
            script.write_text(_wrk.lua_script(bodies))
            yield Stack(lb, replicas, script)
    finally:
        redis.stop()


def _wait_gone(pid: int, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and _state(pid) not in ("gone", "Z"):  # Z: exited, not yet reaped
        time.sleep(0.1)
    if _state(pid) not in ("gone", "Z"):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        pytest.fail(f"worker {pid} outlived its killed server by {timeout_s} s")


def _state(pid: int) -> str:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return "gone"
    return stat[stat.rindex(")") + 2:].split()[0]


def _plans(lb: local.Nginx, answered_at_least: int = 0) -> list[local.LogEntry]:
    """The plan requests of nginx's access log. nginx writes a request's line after sending its response, so
    the last lines of a run may land just after wrk has counted their answers: wait (a few seconds at most)
    until at least ``answered_at_least`` answered requests are logged."""
    deadline = time.monotonic() + 5.0
    while True:
        plans = [e for e in local.read_access_log(lb.access_log) if e.uri == "/v1/plan"]
        if sum(e.status != CLIENT_CLOSED for e in plans) >= answered_at_least or time.monotonic() > deadline:
            return plans
        time.sleep(0.05)


@pytest.mark.parametrize("args, words", [(["notanaddress"], "upstreams must be 127.0.0.1:PORT"),
                                         (["127.0.0.1:8001", "--listen", "99999"], "a port is 1-65535")])
def test_the_render_command_refuses_what_nginx_cannot_use_in_one_line(args: list[str], words: str) -> None:
    """(found by the session-13 cli-audit: a ValueError traceback for the address, and port 99999 rendered
    into a config nginx refuses)"""
    out = subprocess.run([sys.executable, str(Path(local.__file__)), *args], capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 2 and words in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_render_for_local_ports(tmp_path: Path) -> None:
    conf = local.render(["127.0.0.1:8001", "127.0.0.1:8002"], 18080, tmp_path)
    assert "server 127.0.0.1:8001 max_fails=3 fail_timeout=10s;" in conf
    assert "server 127.0.0.1:8002 max_fails=3 fail_timeout=10s;" in conf
    assert "planner:8000" not in conf and "listen 127.0.0.1:18080;" in conf and "/tmp/" not in str(
        conf).replace(str(tmp_path), "")
    assert "proxy_next_upstream error timeout" in conf  # the config under test keeps its retry rules
    with pytest.raises(ValueError, match="127.0.0.1:PORT"):
        local.render(["10.0.0.1:80"], 18080, tmp_path)
    nginx = local.nginx_binary()
    if nginx:
        (tmp_path / "nginx.conf").write_text(conf)
        out = subprocess.run([nginx, "-t", "-p", str(tmp_path), "-c", str(tmp_path / "nginx.conf"), "-e",
                              str(tmp_path / "error.log")], capture_output=True, text=True, timeout=30)
        assert out.returncode == 0, out.stderr


def test_a_clients_request_id_goes_through_nginx(stack: Stack) -> None:
    """The SDK sends one X-Request-ID for a call and its retries: the replica logs and answers that id, not one
    of nginx's; without one (or with one the service does not take) the answer still carries an id (noticed by
    the session-13 CLI audit: nginx replaced every client's id with its own $request_id)."""
    with httpx.Client(base_url=stack.lb.url, timeout=10) as c:
        assert c.get("/healthz", headers={"X-Request-ID": "robot-7.call-42"}).headers["x-request-id"] == \
            "robot-7.call-42"
        for headers in ({}, {"X-Request-ID": "not an id!"}):
            rid = c.get("/healthz", headers=headers).headers["x-request-id"]
            assert len(rid) == 32 and rid != "not an id!", rid


def test_nginx_drops_idle_upstream_connections_before_the_replicas_do(tmp_path: Path) -> None:
    """nginx's upstream keepalive_timeout is below the replicas' FUSION_KEEP_ALIVE_S, so nginx never reuses a
    connection a replica is closing (a 502, or a retry, in the race). Noticed by the session-13 CLI audit:
    nginx's default 60 s against the service's 5 s."""
    import re

    from service.config import Settings

    conf = local.render(["127.0.0.1:8001"], 18080, tmp_path)
    upstream = re.search(r"upstream planner \{(.*?)\}", conf, re.S)
    assert upstream is not None
    timeout = re.search(r"keepalive_timeout (\d+)s;", upstream.group(1))
    assert timeout is not None and float(timeout.group(1)) < Settings.model_fields["keep_alive_s"].default


def test_both_replicas_serve_through_nginx(stack: Stack) -> None:
    result = _wrk.run_wrk(stack.lb.url, stack.script, connections=CONNECTIONS, duration_s=2)
    assert result.requests > 20 and result.non_2xx == 0 and result.socket_errors == 0, result
    plans = _plans(stack.lb, answered_at_least=result.requests)
    answered = [e for e in plans if e.status != CLIENT_CLOSED]
    assert all(e.status == 200 for e in answered), {e.status for e in answered}
    assert len(answered) >= result.requests and len(plans) - len(answered) <= CONNECTIONS
    served = {addr: sum(1 for e in answered if e.upstreams[-1] == addr) for addr in stack.replicas}
    # least_conn over two equal replicas: each gets a real share, not a stray request
    assert all(n >= 0.1 * len(answered) for n in served.values()), served


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_stopping_a_replica_loses_only_what_was_in_flight_on_it(stack: Stack, sig: signal.Signals) -> None:
    """SIGTERM as `docker stop` sends it (the replica drains and exits); SIGKILL as a crash or an OOM kill
    (its connections reset mid-request: nginx may retry those on the other replica, all calls being pure)."""
    (kept, _), (stopped, proc) = stack.replicas.items()
    # every process the replica started (planner workers, map decoders, multiprocessing's resource tracker):
    # a killed server cannot stop them, so each must notice by itself that its server is gone
    orphans = [p for p in _wrk.descendants(proc.pid) if p != proc.pid]
    assert len(orphans) >= 2, orphans  # at least its planner worker and its map decoder
    stop_at: list[float] = []

    def stop() -> None:
        stop_at.append(time.time())
        proc.send_signal(sig)

    timer = threading.Timer(1.5, stop)
    timer.start()
    try:
        result = _wrk.run_wrk(stack.lb.url, stack.script, connections=CONNECTIONS, duration_s=4)
    finally:
        timer.cancel()
    assert stop_at, "the replica was not stopped during the run"
    assert proc.wait(20) is not None
    for pid in orphans:  # they follow their server
        _wait_gone(pid, 10)
    t_stop = stop_at[0]
    plans = _plans(stack.lb)
    on_stopped = [e for e in plans if stopped in e.upstreams]
    in_flight = [e for e in on_stopped if e.start <= t_stop + 0.002 and e.end >= t_stop - 0.002]
    failed = [e for e in plans if e.status != 200 and e.status != CLIENT_CLOSED]
    lost = result.non_2xx + result.socket_errors
    # every error the client saw is a request that was on the stopped replica when it was stopped
    assert all(e in in_flight for e in failed), (failed, t_stop)
    assert lost <= len(in_flight) and len(failed) == result.non_2xx, (result, failed, len(in_flight))
    assert sum(1 for e in plans if e.status == CLIENT_CLOSED) <= CONNECTIONS  # only wrk's own last requests
    # both served before the stop, and the kept replica alone served the rest of the run
    assert any(e.status == 200 and e.end < t_stop and e.upstreams[-1] == stopped for e in plans)
    after = [e for e in plans if e.start > t_stop + 0.5 and e.status != CLIENT_CLOSED]
    assert after and all(e.status == 200 and e.upstreams[-1] == kept for e in after), after[:5]
    print(f"\n{result.requests} requests, {len(in_flight)} in flight on the stopped replica, {lost} lost, "
          f"{sum(1 for e in plans if len(e.upstreams) > 1)} retried by nginx on the other replica")
