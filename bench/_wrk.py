"""Driving Debian's ``wrk`` for the service benchmarks: a Lua script that cycles a list of JSON bodies, a
bounded run on 127.0.0.1, and its summary as numbers; plus servers in their own process groups, /proc CPU
times and the .scen queries. Shared by bench/service.py, bench/lb.py and their tests."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf("SC_CLK_TCK")
_MARK = "WRK_JSON "

# done() runs once after the run; latency is in microseconds. errors.status counts answers >= 400.
_LUA = """
local bodies = {
%(bodies)s
}
local i = 0
local headers = {["Content-Type"] = "application/json"}%(extra_headers)s
request = function()
  i = i %% #bodies + 1
  return wrk.format("POST", "%(path)s", headers, bodies[i])
end
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format('%(mark)s{"requests": %%d, "duration_us": %%d, "bytes": %%d, "non_2xx": %%d, ' ..
    '"connect": %%d, "read": %%d, "write": %%d, "timeout": %%d, "p50_us": %%d, "p90_us": %%d, ' ..
    '"p99_us": %%d, "max_us": %%d}\\n', summary.requests, summary.duration, summary.bytes, e.status,
    e.connect, e.read, e.write, e.timeout, latency:percentile(50), latency:percentile(90),
    latency:percentile(99), latency.max))
end
"""


class WrkMissing(RuntimeError):
    pass


def wrk_binary() -> str:
    path = shutil.which("wrk")
    if not path:
        raise WrkMissing("wrk is not installed: `apt-get install wrk` (Debian's package; .ci/run installs it)")
    return path


@dataclass(frozen=True)
class WrkResult:
    requests: int
    duration_s: float
    non_2xx: int
    socket_errors: int
    p50_ms: float
    p90_ms: float
    p99_ms: float
    max_ms: float

    @property
    def rps(self) -> float:
        return self.requests / self.duration_s if self.duration_s > 0 else 0.0


def _lua_string(s: str) -> str:
    return json.dumps(s)  # a JSON string literal is a valid Lua string literal for ASCII content


def lua_script(bodies: list[dict], path: str = "/v1/plan", headers: dict[str, str] | None = None) -> str:
    encoded = ",\n".join(_lua_string(json.dumps(b, separators=(",", ":"))) for b in bodies)
    extra = "".join(f"\nheaders[{_lua_string(k)}] = {_lua_string(v)}" for k, v in (headers or {}).items())
    return _LUA % {"bodies": encoded, "path": path, "mark": _MARK, "extra_headers": extra}


def run_wrk(url: str, script: Path, *, connections: int, duration_s: float, threads: int = 1,
            timeout_s: float = 10.0) -> WrkResult:
    """One bounded wrk run (``threads`` <= ``connections``) against ``url`` on 127.0.0.1."""
    assert url.startswith("http://127.0.0.1:"), url
    duration = max(1, round(duration_s))
    cmd = [wrk_binary(), "-t", str(min(threads, connections)), "-c", str(connections), "-d", f"{duration}s",
           "--timeout", f"{timeout_s:g}s", "-s", str(script), url]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=duration + timeout_s + 30)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith(_MARK)), None)
    if out.returncode != 0 or line is None:
        raise RuntimeError(f"wrk failed ({out.returncode}): {out.stdout}\n{out.stderr}")
    s = json.loads(line[len(_MARK):])
    return WrkResult(requests=s["requests"], duration_s=s["duration_us"] / 1e6, non_2xx=s["non_2xx"],
                     socket_errors=s["connect"] + s["read"] + s["write"] + s["timeout"],
                     p50_ms=s["p50_us"] / 1000, p90_ms=s["p90_us"] / 1000, p99_ms=s["p99_us"] / 1000,
                     max_ms=s["max_us"] / 1000)


# -- queries -------------------------------------------------------------------------------------------
def scen_queries(data: Path, name: str) -> list[tuple[list[int], list[int]]]:
    rows = [ln.split("\t") for ln in (data / f"{name}.map.scen").read_text().splitlines()[1:] if ln.strip()]
    return [([int(r[4]), int(r[5])], [int(r[6]), int(r[7])]) for r in rows]


# -- processes -----------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_group(proc: subprocess.Popen, grace_s: float = 15.0) -> None:
    """SIGTERM the process group (the server and its workers), SIGKILL what is left after ``grace_s``."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            pass
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # stragglers of the group (workers) too
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(5)


def wait_http(url: str, path: str, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    end = time.monotonic() + timeout_s
    with httpx.Client(base_url=url, timeout=2) as c:
        while time.monotonic() < end:
            if proc.poll() is not None:
                raise RuntimeError(f"{proc.args} exited with {proc.returncode}")
            with contextlib.suppress(httpx.TransportError):
                if c.get(path).status_code == 200:
                    return
            time.sleep(0.1)
    raise TimeoutError(f"{url}{path} not ready after {timeout_s} s")


@contextlib.contextmanager
def process(cmd: list[str], url: str, ready_path: str, log: Path, env: dict[str, str] | None = None
            ) -> Iterator[subprocess.Popen]:
    """A server in its own process group on 127.0.0.1, ready when yielded, always stopped with its group."""
    with log.open("w") as fh:
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True,
                                env={**os.environ, **(env or {})})
        try:
            try:
                wait_http(url, ready_path, proc)
            except (RuntimeError, TimeoutError) as exc:
                raise RuntimeError(f"{exc}; log:\n{log.read_text()[-3000:]}") from None
            yield proc
        finally:
            stop_group(proc)


@contextlib.contextmanager
def service(workdir: Path, workers: int, env: dict[str, str] | None = None, port: int | None = None
            ) -> Iterator[tuple[str, subprocess.Popen]]:
    """``fusion-planner serve --workers N`` on 127.0.0.1 with the debug endpoints (worker pids)."""
    port = port or free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
           "--workers", str(workers), "--log-level", "warning"]
    full_env = {"FUSION_DEBUG_ENDPOINTS": "true", "FUSION_REQUEST_TIMEOUT_S": "60", **(env or {})}
    with process(cmd, url, "/readyz", workdir / f"service-{port}.log", full_env) as proc:
        yield url, proc


@contextlib.contextmanager
def redis_server(workdir: Path) -> Iterator[str]:
    """Debian's redis-server on 127.0.0.1 without persistence (its URL), always stopped."""
    binary = shutil.which("redis-server")
    if not binary:
        raise RuntimeError("redis-server is not installed (apt-get install redis-server)")
    port = free_port()
    proc = subprocess.Popen([binary, "--port", str(port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
                             "--dir", str(workdir)], stdout=subprocess.DEVNULL, start_new_session=True)
    try:
        end = time.monotonic() + 10
        while True:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2) as s:
                s.sendall(b"PING\r\n")
                if s.recv(16).startswith(b"+PONG"):
                    break
            if time.monotonic() > end or proc.poll() is not None:
                raise RuntimeError("redis-server did not start")
            time.sleep(0.05)
        yield f"redis://127.0.0.1:{port}/0"
    finally:
        stop_group(proc)


def cpu_ticks(pid: int) -> int:
    """utime + stime of one process, in clock ticks (0 when it is gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "; comm may hold spaces
    return int(fields[11]) + int(fields[12])


def descendants(pid: int) -> list[int]:
    """``pid`` and every process below it (from /proc's parent pids)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            ppid = int(stat[stat.rindex(")") + 2:].split()[1])
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


def worker_pids(url: str, root_pid: int) -> list[int]:
    """The planner workers: from /v1/_debug/workers, else the leaves of the root's process tree that are not
    multiprocessing's resource tracker (a forkserver has the workers below it, so it is no leaf)."""
    with contextlib.suppress(httpx.HTTPError, KeyError, ValueError, TypeError):
        r = httpx.get(url + "/v1/_debug/workers", timeout=5)
        if r.status_code == 200:
            pids = [int(p) for p in r.json()["pids"] if p]
            if pids:
                return pids
    tree = descendants(root_pid)
    parents = {_ppid(p) for p in tree}
    return [p for p in tree if p != root_pid and p not in parents and b"resource_tracker" not in _cmdline(p)]


def _ppid(pid: int) -> int:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0
    return int(stat[stat.rindex(")") + 2:].split()[1])


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def machine_busy_ticks() -> int:
    """Busy clock ticks of all cores: user, nice, system and steal of /proc/stat's cpu line. Not irq and
    softirq: loopback TCP is processed there for our own traffic, and may not be charged to any process."""
    user, nice, system, _idle, _iowait, _irq, _softirq, steal = (
        int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9])
    return user + nice + system + steal


class CpuMeter:
    """CPU seconds of a process tree between start() and stop(), split into the workers and the rest, and
    the busy time of the rest of the machine (wrk and whatever else shares it)."""

    def __init__(self, root_pid: int, workers: list[int]) -> None:
        self.root_pid, self.workers = root_pid, workers

    def _sample(self) -> dict[int, int]:
        return {p: cpu_ticks(p) for p in set(descendants(self.root_pid)) | set(self.workers)}

    def start(self) -> None:
        self._before = self._sample()
        self._machine = machine_busy_ticks()

    def stop(self) -> tuple[float, dict[int, float], float]:
        """(seconds of the non-worker processes, {worker pid: seconds}, seconds of everything else)."""
        after = self._sample()
        machine = (machine_busy_ticks() - self._machine) / CLK_TCK
        delta = {p: (after.get(p, 0) - self._before.get(p, 0)) / CLK_TCK for p in after}
        api = sum(v for p, v in delta.items() if p not in self.workers)
        workers = {p: delta.get(p, 0.0) for p in self.workers}
        return api, workers, max(0.0, machine - api - sum(workers.values()))
