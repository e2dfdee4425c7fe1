"""The kernel path: namespaces + veth + htb, removed on exit and on error (root, Linux)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from netem import get_profile, predict
from netem.errors import TcError
from netem.model import latency_only  # noqa: F401  (documents the userspace half)
from netem.tc import ip_rate_bps, netns_exec, tc_link, tc_unavailable

PREFIX = f"nt{os.getpid() % 100000}"


def _namespaces() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout


def _permitted() -> str | None:
    reason = tc_unavailable()
    if reason:
        return reason
    probe = f"{PREFIX}-probe"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"cannot create network namespaces here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


REASON = _permitted()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")

SERVER = """
import socket, sys
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind((sys.argv[1], 9100)); s.listen(); print("ready", flush=True)
c, _ = s.accept(); n = 0
while (b := c.recv(65536)): n += len(b)
c.sendall(str(n).encode()); c.close()
"""
CLIENT = """
import socket, sys, time
n = int(sys.argv[2]); c = socket.create_connection((sys.argv[1], 9100))
t = time.monotonic(); c.sendall(bytes(n)); c.shutdown(socket.SHUT_WR)
got = c.recv(100); print(time.monotonic() - t, got.decode())
"""


def test_rate_is_shaped_in_the_kernel_and_everything_is_removed() -> None:
    profile = get_profile("dsrc-27")
    with tc_link(profile, prefix=PREFIX) as link:
        assert link.vehicle_ns in _namespaces() and link.edge_ns in _namespaces()
        qdisc = subprocess.run(
            netns_exec(link.edge_ns, ["tc", "qdisc", "show", "dev", link.edge_dev]),
            capture_output=True, text=True,
        ).stdout  # fmt: skip
        assert "htb" in qdisc
        server = subprocess.Popen(
            netns_exec(link.edge_ns, [sys.executable, "-c", SERVER, link.edge_ip]),
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            assert server.stdout is not None and server.stdout.readline().strip() == "ready"
            out = subprocess.run(
                netns_exec(link.vehicle_ns, [sys.executable, "-c", CLIENT, link.edge_ip, "300000"]),
                capture_output=True, text=True, timeout=20,
            ).stdout.split()  # fmt: skip
        finally:
            server.wait(5)
        took, got = float(out[0]), int(out[1])
    assert got == 300_000
    # The kernel holds the rate (htb); latency stays in userspace where there is no netem.
    rate_only = predict(profile, 300_000).total_s - predict(profile, 0).total_s
    assert took == pytest.approx(rate_only, rel=0.15)
    assert ip_rate_bps(profile) == pytest.approx(8 * 1500 / 799.5e-6)
    assert PREFIX not in _namespaces()


def test_an_error_midway_removes_what_was_made(monkeypatch: pytest.MonkeyPatch) -> None:
    import netem.tc

    def broken(*args: object) -> bool:
        raise TcError("tc: simulated failure")

    monkeypatch.setattr(netem.tc, "_shape", broken)
    with pytest.raises(TcError, match="simulated"), tc_link(get_profile("dsrc-6"), prefix=PREFIX):
        pass
    assert PREFIX not in _namespaces()
    time.sleep(0)


def test_namespaces_in_use_are_refused_and_kept() -> None:
    subprocess.run(["ip", "netns", "add", f"{PREFIX}-veh"], check=True)
    try:
        with pytest.raises(TcError, match="exists"), tc_link(get_profile("dsrc-6"), prefix=PREFIX):
            pass
        assert f"{PREFIX}-veh" in _namespaces()  # not ours: left alone
    finally:
        subprocess.run(["ip", "netns", "del", f"{PREFIX}-veh"], check=False)
