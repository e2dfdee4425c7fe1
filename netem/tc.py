"""The kernel path: two network namespaces joined by a veth pair, rate-shaped with htb.

``tc_link(profile)`` creates ``<prefix>-veh`` (the vehicle side, ``10.203.0.1``) and
``<prefix>-edge`` (the edge side, ``10.203.0.2``), joined by the veth pair
``<prefix>-v`` / ``<prefix>-e``, and shapes each side's egress with an htb class at the
profile's *IP-level* rate: one MTU-sized IP packet per model frame cost,
``8 * MTU / frame_cost_s(MSS) * service_fraction`` (4.99 Mbit/s of IP packets for ``dsrc-6``),
so a bulk TCP transfer takes what :func:`netem.model.predict` says for one sender. GSO is
turned off on the pair (``gso_max_size``) so the qdisc sees wire-sized packets.

What the kernel cannot do here, and where it goes instead:

- delay, jitter and loss need the ``netem`` qdisc. Where ``tc qdisc add ... netem`` works it
  is attached below the htb class (``delay base jitter loss p``); where the kernel has no
  netem (this project's CI kernel), they stay in userspace: run ``netem proxy
  --latency-only`` in front of the server (``TcLink.kernel_delay`` says which).
- the two directions are two qdiscs: the kernel cannot make the uplink and the downlink
  share one medium as DSRC does, nor model contention between senders (htb shares its rate
  fairly, without backoff). The userspace channel does both.

Everything created is removed on exit from the ``with`` block, also on an error or Ctrl-C:
deleting a namespace removes its end of the veth pair and its qdiscs. Needs Linux, root
(``CAP_NET_ADMIN``), ``ip`` and ``tc``; :func:`tc_unavailable` says why not where not.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

from netem.errors import TcError
from netem.model import frame_cost_s
from netem.profile import LinkProfile

__all__ = ["TcLink", "ip_rate_bps", "netns_exec", "tc_link", "tc_unavailable"]

log = logging.getLogger(__name__)

_SUBNET = "10.203.0"


@dataclass(frozen=True)
class TcLink:
    """What :func:`tc_link` set up: namespaces, devices, addresses, the htb rate (bit/s of IP
    packets) and whether delay/loss are in the kernel (``kernel_delay``)."""

    profile: str
    vehicle_ns: str
    edge_ns: str
    vehicle_dev: str
    edge_dev: str
    vehicle_ip: str
    edge_ip: str
    rate_bps: float
    kernel_delay: bool


def ip_rate_bps(profile: LinkProfile) -> float:
    """The htb rate (bit/s, IP packets) that makes one MTU packet take one model frame cost."""
    if profile.ideal:
        raise TcError(f"{profile.name}: the ideal link has no rate to shape")
    cost = frame_cost_s(profile, profile.mss_bytes, 1)
    return 8 * profile.mtu_bytes / cost * profile.service_fraction


def netns_exec(ns: str, argv: Sequence[str]) -> list[str]:
    """The command line that runs ``argv`` inside namespace ``ns``."""
    return ["ip", "netns", "exec", ns, *argv]


def tc_unavailable() -> str | None:
    """Why the kernel path cannot run here (not Linux, not root, no ip/tc), or None."""
    if not sys.platform.startswith("linux"):
        return f"netem tc needs Linux (this is {sys.platform})"
    if os.geteuid() != 0:
        return "netem tc needs root (CAP_NET_ADMIN) to create network namespaces"
    missing = [tool for tool in ("ip", "tc") if shutil.which(tool) is None]
    if missing:
        return f"netem tc needs {' and '.join(missing)} (iproute2) on PATH"
    return None


def _run(argv: Sequence[str], *, check: bool = True) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(list(argv), capture_output=True, text=True, check=False)
    if check and result.returncode != 0:
        detail = " ".join((result.stderr or result.stdout).split())
        raise TcError(f"{' '.join(argv)}: {detail or f'exit {result.returncode}'}")
    return result


def _shape(ns: str, dev: str, profile: LinkProfile, rate_bps: float) -> bool:
    """htb on ``dev``'s egress at ``rate_bps``; netem below it where the kernel has it.
    Returns whether delay/loss went into the kernel."""
    tc = ["ip", "netns", "exec", ns, "tc"]
    rate = f"{rate_bps:.0f}bit"
    burst = str(profile.mtu_bytes + 14)  # one packet: shape packet by packet
    _run([*tc, "qdisc", "add", "dev", dev, "root", "handle", "1:", "htb", "default", "10"])
    htb = ["rate", rate, "ceil", rate, "burst", burst, "cburst", burst, "quantum", burst]
    _run([*tc, "class", "add", "dev", dev, "parent", "1:", "classid", "1:10", "htb", *htb])
    delay = [
        "delay",
        f"{profile.base_latency_s * 1e3:.3f}ms",
        f"{profile.jitter_s * 1e3:.3f}ms",
        "loss",
        f"{100 * profile.frame_loss:.4f}%",
    ]
    result = _run(
        [*tc, "qdisc", "add", "dev", dev, "parent", "1:10", "handle", "10:", "netem", *delay],
        check=False,
    )
    if result.returncode != 0:
        log.debug("tc netem on %s: %s", dev, " ".join(result.stderr.split()))
        return False
    return True


@contextmanager
def tc_link(profile: LinkProfile, *, prefix: str = "netem") -> Iterator[TcLink]:
    """Create the namespaces, the veth pair and the shaping; remove them all on exit."""
    reason = tc_unavailable()
    if reason:
        raise TcError(reason)
    rate = ip_rate_bps(profile)
    veh, edge = f"{prefix}-veh", f"{prefix}-edge"
    vdev, edev = f"{prefix}-v", f"{prefix}-e"
    created: list[str] = []
    try:
        for ns in (veh, edge):
            _run(["ip", "netns", "add", ns])
            created.append(ns)
        _run(["ip", "link", "add", vdev, "type", "veth", "peer", "name", edev])
        created.append(vdev)
        _run(["ip", "link", "set", vdev, "netns", veh])
        _run(["ip", "link", "set", edev, "netns", edge])
        created.remove(vdev)  # both ends moved: deleting the namespaces removes the pair
        kernel_delay = True
        for ns, dev, host in ((veh, vdev, 1), (edge, edev, 2)):
            ipn = ["ip", "-n", ns]
            _run([*ipn, "addr", "add", f"{_SUBNET}.{host}/30", "dev", dev])
            # Wire-sized packets at the qdisc: no 64 kB GSO super-packets (older iproute2
            # lacks the knob; htb then still holds the rate, in coarser bursts).
            _run([*ipn, "link", "set", dev, "gso_max_size", str(profile.mtu_bytes)], check=False)
            _run([*ipn, "link", "set", dev, "up"])
            _run([*ipn, "link", "set", "lo", "up"])
            kernel_delay = _shape(ns, dev, profile, rate) and kernel_delay
        link = TcLink(
            profile=profile.name,
            vehicle_ns=veh,
            edge_ns=edge,
            vehicle_dev=vdev,
            edge_dev=edev,
            vehicle_ip=f"{_SUBNET}.1",
            edge_ip=f"{_SUBNET}.2",
            rate_bps=rate,
            kernel_delay=kernel_delay,
        )
        where = "in the kernel (netem)" if kernel_delay else "in userspace (no netem qdisc)"
        log.info("tc link up: %s (%s) <-> %s (%s), htb %.3f Mbit/s, delay/loss %s", veh,
                 link.vehicle_ip, edge, link.edge_ip, rate / 1e6, where)  # fmt: skip
        yield link
    finally:
        if vdev in created:  # a move failed: the pair (or one end) is still in this namespace
            _run(["ip", "link", "del", vdev], check=False)
        for ns in reversed(created):
            if ns != vdev:
                _run(["ip", "netns", "del", ns], check=False)
        log.info("tc link down: removed %s", ", ".join(created) or "nothing")
