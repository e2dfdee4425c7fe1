"""The ``netem`` console entry: ``proxy`` (the shaping TCP proxy), ``tc`` (kernel shaping
between network namespaces) and ``profiles`` (the presets as a table).

Errors: an unknown profile or a malformed address is a usage error, one line on stderr and
exit code 2 (click's convention, as for any bad option); every other
:class:`~netem.errors.LinkError` or OS error (a port in use, no permission for ``tc``) is one
line and exit code 1. Here, and only here.
"""

from __future__ import annotations

import asyncio
import logging
import random
import subprocess
import sys
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from netem import __version__
from netem.channel import SharedChannel
from netem.errors import LinkError, UnknownProfileError
from netem.model import frame_cost_s, frame_s, goodput_bps, latency_only, mean_latency_s
from netem.presets import PROFILES, get_profile

__all__ = ["app", "main", "parse_address", "profiles_table"]

app = typer.Typer(
    name="netem",
    help="DSRC / V2X link emulator: one shared radio channel per cell, applied to real bytes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _show_version(value: bool) -> None:
    if value:
        print(f"netem {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_show_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """The link emulator's command line (the commands below)."""


class _UsageError(LinkError):
    """A malformed option value (exit 2)."""


def parse_address(text: str, option: str) -> tuple[str, int]:
    """``HOST:PORT`` -> ``(host, port)``; IPv6 hosts in brackets (``[::1]:9000``)."""
    host, sep, port = text.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise _UsageError(f"{option}: expected HOST:PORT, got {text!r}")
    return host, int(port)


def _logging(level: str) -> None:
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )


ProfileOption = Annotated[
    str, typer.Option(help=f"Link preset: {', '.join(PROFILES)}.", metavar="NAME")
]
SeedOption = Annotated[int, typer.Option(help="Seed of the channel's backoff, loss and jitter.")]
LogOption = Annotated[str, typer.Option(help="Log level (debug, info, warning).")]


@app.command()
def proxy(
    listen: Annotated[str, typer.Option(help="Where to listen, HOST:PORT (port 0: any).")] = (
        "127.0.0.1:9000"
    ),
    upstream: Annotated[str, typer.Option(help="The server, HOST:PORT.")] = "127.0.0.1:8000",
    profile: ProfileOption = "dsrc-6",
    seed: SeedOption = 0,
    latency_only_: Annotated[
        bool,
        typer.Option(
            "--latency-only",
            help="Add only the profile's latency and jitter (beside `netem tc`, whose kernel "
            "shapes the rate).",
        ),
    ] = False,
    log_level: LogOption = "info",
) -> None:
    """Shape every connection from LISTEN to UPSTREAM, both ways, over one shared channel."""
    link = get_profile(profile)
    listen_at, upstream_at = (
        parse_address(listen, "--listen"),
        parse_address(upstream, "--upstream"),
    )
    _logging(log_level)
    from netem.proxy import serve

    channel = SharedChannel(latency_only(link) if latency_only_ else link, random.Random(seed))
    asyncio.run(serve(channel, listen_at, upstream_at))


@app.command(context_settings={"allow_interspersed_args": False})
def tc(
    command: Annotated[
        list[str] | None,
        typer.Argument(help="Run this in the vehicle namespace, then tear down (else: wait)."),
    ] = None,
    profile: ProfileOption = "dsrc-6",
    prefix: Annotated[str, typer.Option(help="Name prefix of the namespaces and devices.")] = (
        "netem"
    ),
    log_level: LogOption = "info",
) -> None:
    """Create <prefix>-veh and <prefix>-edge namespaces joined by a rate-shaped veth pair
    (Linux, root); remove them on exit, Ctrl-C or SIGTERM."""
    link_profile = get_profile(profile)
    _logging(log_level)
    import signal

    from netem.tc import netns_exec, tc_link

    def _stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _stop)
    with tc_link(link_profile, prefix=prefix) as link:
        typer.echo(
            f"{link.vehicle_ns} {link.vehicle_ip} <-> {link.edge_ns} {link.edge_ip}: "
            f"htb {link.rate_bps / 1e6:.3f} Mbit/s each way"
        )
        if not link.kernel_delay:
            typer.echo(
                "no netem qdisc in this kernel: delay and loss stay in userspace, e.g. "
                f"ip netns exec {link.edge_ns} netem proxy --latency-only --profile {profile} "
                f"--listen {link.edge_ip}:9000 --upstream 127.0.0.1:8000"
            )
        typer.echo(f"run: ip netns exec {link.edge_ns} <server>  |  {link.vehicle_ns} <client>")
        if command:
            code = subprocess.call(netns_exec(link.vehicle_ns, command))
        else:
            try:
                signal.pause()
            except KeyboardInterrupt:
                code = 0
    raise typer.Exit(code)


def profiles_table() -> Table:
    """The presets: rate, goodput of one sender, airtime of a 1500 B IP packet's data frame and
    what the MAC adds to it (AIFS, mean backoff, SIFS + ACK), latency, loss, service time."""
    table = Table(title="netem link presets (model, one sender)")
    for name, justify in (
        ("profile", "left"),
        ("access", "left"),
        ("PHY Mbit/s", "right"),
        ("goodput Mbit/s", "right"),
        ("1500 B data µs", "right"),
        ("+ MAC µs", "right"),
        ("latency ms", "right"),
        ("loss %", "right"),
        ("service %", "right"),
    ):
        table.add_column(name, justify=justify, no_wrap=True)  # type: ignore[arg-type]
    for name, p in PROFILES.items():
        if p.ideal:
            table.add_row(name, "-", "inf", "inf", "0", "0", "0", "0", "100")
            continue
        table.add_row(
            name,
            p.access,
            f"{p.phy_rate_bps / 1e6:g}",
            f"{goodput_bps(p) / 1e6:.2f}",
            f"{frame_s(p, p.mss_bytes) * 1e6:.1f}",
            f"{(frame_cost_s(p, p.mss_bytes) - frame_s(p, p.mss_bytes)) * 1e6:.1f}",
            f"{mean_latency_s(p) * 1e3:g} ± {p.jitter_s * 1e3:g}",
            f"{100 * p.frame_loss:.1f}",
            f"{100 * p.service_fraction:g}",
        )
    return table


@app.command()
def profiles() -> None:
    """Print the link presets (goodput and frame airtime from the model, one sender)."""
    console = Console()
    Console(width=max(console.width, 140)).print(profiles_table())


def main() -> None:
    """Console entry: run the app; our errors become one line and exit code 2 or 1."""
    try:
        app()
    except (UnknownProfileError, _UsageError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except (LinkError, OSError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
