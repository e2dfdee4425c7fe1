"""The ``vehicle-client`` console entry: replay a frame directory against an edge; ``keygen``.

Thin (STYLE.md habit 10): parse, build a :class:`~vehicle_client.config.ClientConfig`, call
:func:`vehicle_client.session.prepare` / :func:`~vehicle_client.session.run`, render (rich).

Exit codes, here and only here: 0 every capture answered; 1 an error (the edge unreachable,
a refusal that stops the run or a vehicle, a negotiation mismatch, a bad option value or
file: one line on stderr, never a traceback); 2 usage (click's convention); 3 the run
finished but some frames were skipped, dropped or timed out; 130 interrupted (Ctrl-C; the
report is still written).
"""

from __future__ import annotations

import re
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.live import Live
from rich.text import Text

from fcooper.cli import version_option
from fcooper.errors import ConfigError, FCooperError, FrameError
from fcooper.heap import retain_freed_memory
from fcooper.mounting import MOUNTING_HELP

__all__ = ["EXIT_CODES", "app", "main"]

EXIT_CODES = {"ok": 0, "error": 1, "incomplete": 3, "interrupted": 130}
_VEHICLE_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")

app = typer.Typer(
    name="vehicle-client",
    help="Emulated connected vehicles: replay a frame directory (one vehicle folder = one car, "
    "several = a fleet on one shared radio channel) on the wall clock, extract VFF/SFF/raw/late "
    "payloads with the shipped model, sign and upload them through an emulated DSRC link to an "
    "F-Cooper edge, and report per stage where the milliseconds and bytes go.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console(soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)


class _UsageError(Exception):
    """A usage error found after parsing (exit 2)."""


def _say(text: str, live: Live | None = None) -> None:
    target = live.console if live is not None else err_console
    target.print(Text(text), highlight=False, soft_wrap=True)


@app.callback(invoke_without_command=True)
def replay(
    ctx: typer.Context,
    frames: Annotated[
        Path | None, typer.Option(help="Frame directory (docs/formats.md): one folder per vehicle.")
    ] = None,
    server: Annotated[
        str | None, typer.Option(help="The edge's base URL, e.g. http://127.0.0.1:8000.")
    ] = None,
    mode: Annotated[
        str, typer.Option(help="vff | sff | raw | late | none (detect alone, no upload).")
    ] = "vff",
    channels: Annotated[
        str | None,
        typer.Option(help="SFF channels sent: a range 55-99, top16 (ranked), or 0,3,7."),
    ] = None,
    foreground: Annotated[
        bool | None,
        typer.Option(
            "--foreground/--no-foreground",
            help="VFF/SFF: send only the cells near the car's own RPN hits (default: on for "
            "vff and sff).",
            show_default=False,
        ),
    ] = None,
    compression: Annotated[str, typer.Option(help="zstd | gzip.")] = "zstd",
    dtype: Annotated[str, typer.Option(help="Feature encoding: f32 | f16 | u8.")] = "u8",
    rate: Annotated[
        float | None,
        typer.Option(help="Captures per second (default: the directory's rate_hz, 1 Hz)."),
    ] = None,
    link: Annotated[
        str,
        typer.Option(
            help="Link preset (netem): dsrc-6, dsrc-27, dsrc-6-alternating, "
            "lte-v2x-20, nr-v2x; ideal = unshaped."
        ),
    ] = "dsrc-6",
    seed: Annotated[int, typer.Option(help="Seed of the link's random draws.")] = 0,
    key: Annotated[Path | None, typer.Option(help="Private key file (one vehicle).")] = None,
    keys_dir: Annotated[
        Path | None, typer.Option(help="Directory of keys, <vehicle>.key per vehicle.")
    ] = None,
    allow_unsigned: Annotated[
        bool,
        typer.Option(
            help="Send UNSIGNED frames (only an edge run with --allow-unsigned takes "
            "them; anyone could send in this vehicle's name)."
        ),
    ] = False,
    report: Annotated[Path | None, typer.Option(help="Write the JSON report here.")] = None,
    frames_limit: Annotated[int | None, typer.Option(help="Replay at most N captures.")] = None,
    vehicles: Annotated[
        str | None, typer.Option(help="Only these vehicles, comma-separated (default: all).")
    ] = None,
    precompute: Annotated[
        bool,
        typer.Option(
            help="Extract every frame before the clock starts (for fleets the CPU "
            "cannot extract live); default: extract at each capture, as a car does."
        ),
    ] = False,
    clock: Annotated[
        str, typer.Option(help="Capture times sent: wall (the wall clock) | scene (as recorded).")
    ] = "wall",
    pose_sigma: Annotated[
        str | None,
        typer.Option(
            metavar="M,DEG",
            help="GPS/IMU accuracy sent with each pose, for the edge's pose gate "
            "(default: the directory's recorded pose-noise sigmas, else none).",
        ),
    ] = None,
    mounting: Annotated[str, typer.Option(help=MOUNTING_HELP)] = "off",
    timeout: Annotated[float, typer.Option(help="Seconds to wait for one answer.")] = 10.0,
    retries: Annotated[
        int, typer.Option(help="Retries of a frame on 429/503 or a connection reset.")
    ] = 3,
    outage: Annotated[
        float,
        typer.Option(
            help="Seconds the edge may refuse connections mid-run (a restart) before the run "
            "stops; captures meanwhile are lost as 'unreachable'."
        ),
    ] = 30.0,
    weights: Annotated[
        Path | None, typer.Option(help="Detector weights (default: the shipped lite weights).")
    ] = None,
    torch_threads: Annotated[int, typer.Option(help="torch CPU threads for extraction.")] = 1,
    live: Annotated[bool, typer.Option(help="Show the live fleet table.")] = True,
    version: Annotated[bool, version_option("vehicle-client")] = False,
) -> None:
    """Replay --frames against --server (or run a subcommand)."""
    if ctx.invoked_subcommand is not None:
        return
    options = {k: v for k, v in locals().items() if k not in ("ctx", "version")}  # the replay's
    try:
        _replay(**options)
    except KeyboardInterrupt:  # before the replay (it handles Ctrl-C itself): no report yet
        err_console.print("interrupted")
        raise typer.Exit(130) from None


def _replay(
    *,
    frames: Path | None,
    server: str | None,
    mode: str,
    channels: str | None,
    foreground: bool | None,
    compression: str,
    dtype: str,
    rate: float | None,
    link: str,
    seed: int,
    key: Path | None,
    keys_dir: Path | None,
    allow_unsigned: bool,
    report: Path | None,
    frames_limit: int | None,
    vehicles: str | None,
    precompute: bool,
    clock: str,
    pose_sigma: str | None,
    mounting: str,
    timeout: float,
    retries: int,
    outage: float,
    weights: Path | None,
    torch_threads: int,
    live: bool,
) -> None:
    if frames is None or server is None:
        raise _UsageError("--frames DIR and --server URL are required (see vehicle-client --help)")
    # The argument errors made most, answered before torch loads (seconds on a small machine);
    # ClientConfig and the reader check the rest, and these again.
    if not frames.is_dir():
        raise FrameError(frames, "no such directory")
    from vehicle_client.config import (
        ClientConfig,
        channel_ranking,
        parse_channels,
        parse_pose_sigma,
    )

    ranking = channel_ranking(weights) if channels and channels.strip().startswith("top") else None
    config = ClientConfig(
        frames=frames,
        server=server,
        mode=mode,
        channels=parse_channels(channels, ranking),
        foreground=foreground,
        compression=compression,
        dtype=dtype,
        rate_hz=rate,
        link=link,
        seed=seed,
        key=key,
        keys_dir=keys_dir,
        allow_unsigned=allow_unsigned,
        report=report,
        frames_limit=frames_limit,
        vehicles=None
        if vehicles is None
        else tuple(v.strip() for v in vehicles.split(",") if v.strip()),
        precompute=precompute,
        clock=clock,
        pose_sigma=parse_pose_sigma(pose_sigma),
        mounting=mounting,
        timeout_s=timeout,
        retries=retries,
        outage_s=outage,
        weights=weights,
    )  # every value checked here, before torch loads: a bad option is answered at once
    import torch

    from vehicle_client.render import fleet_table, frame_line, report_tables
    from vehicle_client.session import prepare, run, write_report

    torch.set_num_threads(max(1, torch_threads))
    if allow_unsigned:
        err_console.print(
            "[bold red]warning:[/] sending UNSIGNED frames (--allow-unsigned): only an edge "
            "started with --allow-unsigned takes them, and anyone on the channel could send "
            "in these vehicles' names"
        )
    session = prepare(config, on_extract=None)
    if session.edge is not None and session.edge.warning:
        _say(f"the edge says: {session.edge.warning}")
    holder: dict[str, Live] = {}

    def on_fleet(fleet: Any) -> None:
        if live and err_console.is_terminal:
            holder["live"] = Live(
                get_renderable=lambda: fleet_table(fleet),
                console=err_console,
                refresh_per_second=4,
                transient=True,
            )
            holder["live"].start()

    try:
        result = run(
            session,
            on_fleet=on_fleet,
            on_message=lambda text: _say(text, holder.get("live")),
            on_frame=lambda record: _log_frame(frame_line(record), "live" in holder),
            command=" ".join(["vehicle-client", *sys.argv[1:]]),
        )
    finally:
        if "live" in holder:
            holder["live"].stop()
    console.print(report_tables(result.report))
    if report is not None:
        console.print(f"report: {write_report(result.report, report)}")
    if result.error is not None:
        raise result.error
    code = EXIT_CODES[result.outcome]
    if result.outcome == "interrupted":
        err_console.print("interrupted")
    if result.outcome == "incomplete":
        _say(_incomplete_line(result.records, session.rate_hz))
    if code:
        raise typer.Exit(code)


_WHY = {
    "dropped": "the vehicle was still busy with its previous capture when the next came due: "
    "extraction and upload take longer than 1 / {rate:g} Hz; replay slower (--rate 1, the "
    "paper's rate) or extract first (--precompute)",
    "timeout": "no answer within --timeout",
    "retry": "the edge was saturated (503/429) through every retry",
    "unreachable": "the edge refused connections (restarting?)",
    "skip_frame": "the edge refused them (see the lines above)",
}


def _incomplete_line(records: Sequence[Any], rate_hz: float) -> str:
    """Why a run that finished left captures unanswered: one line, the counts by reason."""
    counts = Counter(r.status for r in records if r.status not in ("ok", "local"))
    done = len(records) - sum(counts.values())
    parts = [
        f"{n} {status}: " + _WHY.get(status, status).format(rate=rate_hz)
        for status, n in counts.most_common()
    ]
    return f"incomplete: {done} of {len(records)} captures answered; " + "; ".join(parts)


def _log_frame(line: str | None, live: bool) -> None:
    if line is not None and not live:
        _say(line)


@app.command()
def keygen(
    vehicle_id: Annotated[str, typer.Argument(help="The vehicle's id, [A-Za-z0-9_.-]{1,64}.")],
    out: Annotated[Path, typer.Option(help="Directory for <id>.key and <id>.key.pub.")],
    overwrite: Annotated[bool, typer.Option(help="Replace an existing key pair.")] = False,
) -> None:
    """Make a vehicle's Ed25519 key pair and print the line that enrols it at the edge."""
    from vehicle_client.keys import enroll_command
    from vehicle_client.keys import keygen as make_keys

    if not _VEHICLE_ID.fullmatch(vehicle_id):
        raise _UsageError(f"VEHICLE_ID {vehicle_id!r} must match [A-Za-z0-9_.-]{{1,64}}")
    pair = make_keys(vehicle_id, out, overwrite=overwrite)
    console.print(f"private key: {pair.private} (keep it on the vehicle)", highlight=False)
    console.print(f"public key:  {pair.public}", highlight=False)
    console.print("enrol it at the edge:", highlight=False)
    console.print(f"  {enroll_command(vehicle_id, pair)}", highlight=False, soft_wrap=True)


def _line(text: str) -> None:
    err_console.print(
        Text.assemble(("error:", "bold red"), " ", " ".join(text.split())),
        highlight=False,
        soft_wrap=True,
    )


# ClientConfig fields whose flag is not the field in flag form.
_FLAGS = {
    "rate_hz": "--rate",
    "timeout_s": "--timeout",
    "max_retry_after_s": "--retries",
    "outage_s": "--outage",
}


def _flag_message(exc: FCooperError) -> str:
    """A :class:`ConfigError` names the Python field (``rate_hz must be ...``): say the flag."""
    text = str(exc)
    if not isinstance(exc, ConfigError):
        return text
    match = re.match(r"[a-z_]+", text)
    if match is None:
        return text
    field = match.group(0)
    return _FLAGS.get(field, "--" + field.replace("_", "-")) + text[len(field) :]


def main() -> None:
    """Console entry: run the app; our errors become one line and an exit code (module doc)."""
    retain_freed_memory()  # the detector's maps stay paged in between captures (fcooper.heap)
    try:
        app()  # click's standalone mode: usage errors exit 2, typer.Exit its code
    except _UsageError as exc:
        _line(str(exc))
        sys.exit(2)
    except (FCooperError, OSError) as exc:
        _line(_flag_message(exc) if isinstance(exc, FCooperError) else str(exc))
        sys.exit(1)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)
