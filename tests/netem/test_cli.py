"""The ``netem`` console entry: usage errors as one line, the table, a proxy process that
stops cleanly on SIGTERM."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from netem import PROFILES
from netem.cli import app, parse_address

CMD = [sys.executable, "-c", "from netem.cli import main; main()"]


def _netem(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CMD, *args], capture_output=True, text=True, timeout=30, check=False)


def test_unknown_profile_is_one_line_naming_the_choices() -> None:
    result = _netem("proxy", "--profile", "dsrc-9")
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr
    assert result.stderr.startswith("error: unknown link profile 'dsrc-9'")
    assert all(name in result.stderr for name in PROFILES)


def test_bad_address_and_busy_port() -> None:
    bad = _netem("proxy", "--upstream", "localhost")
    assert (
        bad.returncode == 2
        and bad.stderr == "error: --upstream: expected HOST:PORT, got 'localhost'\n"
    )
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = _netem("proxy", "--listen", f"127.0.0.1:{port}")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1


def test_parse_address() -> None:
    assert parse_address("127.0.0.1:9000", "--listen") == ("127.0.0.1", 9000)
    assert parse_address("[::1]:0", "--listen") == ("::1", 0)


def test_profiles_table() -> None:
    result = CliRunner().invoke(app, ["profiles"])
    assert result.exit_code == 0
    assert all(name in result.output for name in PROFILES)
    assert "4.87" in result.output and "2096.0" in result.output  # dsrc-6 goodput, frame µs


@pytest.mark.asyncio
async def test_proxy_process_shapes_and_stops_on_sigterm(http_server: tuple[str, int]) -> None:
    host, port = http_server
    proc = await asyncio.create_subprocess_exec(
        *CMD, "proxy", "--listen", "127.0.0.1:0", "--upstream", f"{host}:{port}",
        "--profile", "dsrc-27", "--seed", "1",
        stderr=asyncio.subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    assert proc.stderr is not None
    try:
        line = (await asyncio.wait_for(proc.stderr.readline(), 20)).decode()
        assert "netem proxy 127.0.0.1:" in line and "dsrc-27" in line, line
        listen = int(line.split("netem proxy 127.0.0.1:")[1].split()[0])
        reader, writer = await asyncio.open_connection("127.0.0.1", listen)
        writer.write(b"POST / HTTP/1.1\r\nContent-Length: 50000\r\n\r\n" + bytes(50_000))
        assert b"X-Got: 50000" in await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 5)
        writer.close()
        log = (await asyncio.wait_for(proc.stderr.readline(), 5)).decode()
        assert "up 500" in log and "down" in log  # one line per connection
        proc.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(proc.wait(), 5) == 0
        rest = (await proc.stderr.read()).decode()
        assert "Traceback" not in rest and "stopping" in rest
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
