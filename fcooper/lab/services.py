"""Real programs run beside the edge on loopback: ``redis-server`` and an nginx balancer.

The tests and ``benchmarks/scale.py`` start them for real (Debian's packages, installed by
.ci/run); where one is not installed :class:`ServiceMissingError` says which package to install.
Each listens on a free port of 127.0.0.1 and keeps its files in a directory of the caller's;
nothing is persisted.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from fcooper.errors import FCooperError

__all__ = ["RedisServer", "ServiceMissingError", "free_port", "nginx"]


class ServiceMissingError(FCooperError):
    """A program these services need is not installed; the message names its package."""


def free_port() -> int:
    """A TCP port of 127.0.0.1 free right now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def _wait_listening(port: int, process: subprocess.Popen[bytes], name: str) -> None:
    deadline = time.monotonic() + 10
    while True:
        with socket.socket() as probe:
            if probe.connect_ex(("127.0.0.1", port)) == 0:
                return
        if process.poll() is not None or time.monotonic() > deadline:
            raise FCooperError(f"{name} did not listen on 127.0.0.1:{port}")
        time.sleep(0.02)


class RedisServer:
    """``redis-server`` on a free port, no persistence, the DEBUG command on (``DEBUG SLEEP``
    makes it slow for real). :meth:`start` again after :meth:`stop` restarts it, empty, on the
    same port (what an edge sees when Redis restarts)."""

    def __init__(self, workdir: Path) -> None:
        if shutil.which("redis-server") is None:
            raise ServiceMissingError(
                "redis-server is not installed (Debian: apt-get install redis-server)"
            )
        self.workdir = workdir
        self.port = free_port()
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self._process: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        command = ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1"]
        command += ["--save", "", "--appendonly", "no", "--enable-debug-command", "local"]
        command += ["--dir", str(self.workdir)]
        self._process = subprocess.Popen(command, stdout=subprocess.DEVNULL)
        _wait_listening(self.port, self._process, "redis-server")

    def stop(self) -> None:
        if self._process is not None:
            self._process.terminate()
            self._process.wait(10)
            self._process = None

    def __enter__(self) -> RedisServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


@contextmanager
def nginx(workdir: Path, upstreams: Sequence[str]) -> Iterator[str]:
    """nginx on a free port balancing over ``upstreams`` (``http://host:port``; round robin,
    kept connections; a replica that refuses the connection is passed over and the request
    sent to the next). Yields its URL."""
    if shutil.which("nginx") is None:
        raise ServiceMissingError("nginx is not installed (Debian: apt-get install nginx-light)")
    port = free_port()
    servers = " ".join(
        f"server {u.removeprefix('http://')} max_fails=1 fail_timeout=10s;" for u in upstreams
    )
    temp = " ".join(
        f"{name}_temp_path {workdir}/{name};"
        for name in ("client_body", "proxy", "fastcgi", "uwsgi", "scgi")
    )
    # As root, nginx's workers run as nobody, who may not enter the caller's directory.
    user = "user root;" if os.geteuid() == 0 else ""
    config = workdir / "nginx.conf"
    config.write_text(f"""
{user} daemon off; worker_processes 1; pid {workdir}/nginx.pid; error_log {workdir}/error.log;
events {{ worker_connections 1024; }}
http {{
  access_log off; {temp}
  client_max_body_size 64m; client_body_buffer_size 1m;
  upstream edges {{ {servers} keepalive 64; }}
  server {{
    listen 127.0.0.1:{port};
    location / {{
      proxy_pass http://edges; proxy_http_version 1.1; proxy_set_header Connection "";
      proxy_next_upstream error timeout; proxy_read_timeout 60s;
    }}
  }}
}}
""")
    log = workdir / "error.log"
    command = ["nginx", "-p", str(workdir), "-e", str(log), "-c", str(config)]
    process = subprocess.Popen(command, stderr=subprocess.DEVNULL)
    try:
        _wait_listening(port, process, f"nginx (see {log})")
        yield f"http://127.0.0.1:{port}"
    finally:
        process.terminate()
        process.wait(10)
