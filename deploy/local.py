"""The compose stack's load balancer without Docker: deploy/nginx.conf rendered for local upstreams, and
Debian's nginx run on it in the foreground on 127.0.0.1 (used by tests/deploy and bench/lb.py).

    python deploy/local.py 127.0.0.1:8001 127.0.0.1:8002 --listen 8080 --prefix /tmp/lb   # prints the config

Only addresses change: the upstream's ``server`` line is repeated per replica with its parameters, the
listener binds 127.0.0.1, the ``/tmp/`` paths move under ``prefix``, and the access log goes to a file in
``prefix`` with the upstream each request went to (``$upstream_addr``: a retried request lists every one).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

CONF = Path(__file__).resolve().parent / "nginx.conf"
_SERVER = re.compile(r"^(\s*)server planner:8000(.*);$", re.M)
_LISTEN = re.compile(r"^(\s*)listen 8080;$", re.M)
_ACCESS = re.compile(r"^(\s*)access_log /dev/stdout;$", re.M)
# start = msec - request_time; upstream_addr / upstream_status list each upstream tried, in order
LOG_FORMAT = "$msec $request_time $status \"$upstream_addr\" \"$upstream_status\" $request_uri"


def render(upstreams: list[str], listen_port: int, prefix: Path, conf: str | None = None) -> str:
    """deploy/nginx.conf for ``upstreams`` ("127.0.0.1:PORT") behind 127.0.0.1:``listen_port``."""
    text = CONF.read_text() if conf is None else conf
    if not upstreams or not all(re.fullmatch(r"127\.0\.0\.1:\d+", u) for u in upstreams):
        raise ValueError(f"upstreams must be 127.0.0.1:PORT, got {upstreams}")
    for pattern, what in ((_SERVER, "server planner:8000"), (_LISTEN, "listen 8080;"),
                          (_ACCESS, "access_log /dev/stdout;")):
        if len(pattern.findall(text)) != 1:
            raise ValueError(f"deploy/nginx.conf must have exactly one '{what}' line to render it")
    text = text.replace("/tmp/", f"{prefix}/")
    text = _SERVER.sub(lambda m: "\n".join(f"{m[1]}server {u}{m[2]};" for u in upstreams), text)
    text = _LISTEN.sub(lambda m: f"{m[1]}listen 127.0.0.1:{listen_port};", text)
    text = _ACCESS.sub(lambda m: f"{m[1]}log_format lb '{LOG_FORMAT}';\n{m[1]}access_log {prefix}/access.log lb;",
                       text)
    return text


def nginx_binary() -> str | None:
    return shutil.which("nginx") or ("/usr/sbin/nginx" if Path("/usr/sbin/nginx").exists() else None)


@dataclass(frozen=True)
class LogEntry:
    end: float  # epoch seconds
    start: float
    status: int
    upstreams: tuple[str, ...]  # every upstream tried, in order
    upstream_statuses: tuple[str, ...]
    uri: str


def _items(field: str) -> tuple[str, ...]:
    """nginx's list of tried upstreams: "a, b" (", " between tries, " : " across internal redirects)."""
    return tuple(p for p in (q.strip() for q in re.split(r"[,:]\s", field)) if p and p != "-")


def read_access_log(path: Path) -> list[LogEntry]:
    out = []
    for line in path.read_text().splitlines():
        m = re.fullmatch(r'(\S+) (\S+) (\d+) "([^"]*)" "([^"]*)" (\S+)', line)
        if not m:
            continue
        end, took = float(m[1]), float(m[2])
        out.append(LogEntry(end, end - took, int(m[3]), _items(m[4]), _items(m[5]), m[6]))
    return out


class Nginx:
    """nginx in the foreground (``daemon off``) in its own process group, on a rendered config."""

    def __init__(self, upstreams: list[str], listen_port: int, prefix: Path | None = None) -> None:
        binary = nginx_binary()
        if binary is None:
            raise FileNotFoundError("nginx is not installed (.ci/run installs Debian's nginx-light)")
        self._own_prefix = prefix is None
        if prefix is None:
            # started as root, nginx's workers drop to "nobody": they must reach the temp paths, so the
            # prefix is a fresh directory others may traverse (not list), not one under a private tmp dir
            prefix = Path(tempfile.mkdtemp(prefix="fusion-lb-"))
            prefix.chmod(0o711)
        prefix.mkdir(parents=True, exist_ok=True)
        self.prefix, self.port = prefix, listen_port
        self.url = f"http://127.0.0.1:{listen_port}"
        self.conf = prefix / "nginx.conf"
        self.conf.write_text(render(upstreams, listen_port, prefix))
        self.access_log = prefix / "access.log"
        self.error_log = prefix / "error.log"
        self.cmd = [binary, "-p", str(prefix), "-c", str(self.conf), "-e", str(self.error_log),
                    "-g", "daemon off;"]
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = 10.0) -> None:
        with self.error_log.open("a") as log:  # the config's error_log is /dev/stderr: this file
            self.proc = subprocess.Popen(self.cmd, stdout=log, stderr=log, start_new_session=True)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"nginx exited with {self.proc.returncode}: {self._errors()}")
            with contextlib.suppress(OSError):
                with urllib.request.urlopen(self.url + "/lb-health", timeout=1) as r:
                    if r.status == 200:
                        return
            time.sleep(0.05)
        self.stop()
        raise TimeoutError(f"nginx did not answer /lb-health: {self._errors()}")

    def _errors(self) -> str:
        return self.error_log.read_text()[-2000:] if self.error_log.exists() else ""

    def stop(self) -> None:
        if self.proc is None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGTERM)  # fast shutdown, master and workers
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)
        self.proc = None

    def close(self) -> None:
        self.stop()
        if self._own_prefix:
            shutil.rmtree(self.prefix, ignore_errors=True)


@contextlib.contextmanager
def nginx(upstreams: list[str], listen_port: int, prefix: Path | None = None) -> Iterator[Nginx]:
    """A running load balancer; ``prefix`` None: a fresh directory, removed afterwards."""
    lb = Nginx(upstreams, listen_port, prefix)
    try:
        lb.start()
        yield lb
    finally:
        lb.close()


def main() -> None:
    ap = argparse.ArgumentParser(description="print deploy/nginx.conf rendered for local upstreams")
    ap.add_argument("upstreams", nargs="+", help="127.0.0.1:PORT of each replica")
    ap.add_argument("--listen", type=int, default=8080)
    ap.add_argument("--prefix", type=Path, default=Path("/tmp/fusion-lb"))
    args = ap.parse_args()
    if not 1 <= args.listen <= 65535:
        ap.error(f"--listen: a port is 1-65535, got {args.listen}")
    try:
        print(render(args.upstreams, args.listen, args.prefix))
    except ValueError as exc:  # a bad upstream: one line, not a traceback
        ap.error(str(exc))


if __name__ == "__main__":
    main()
