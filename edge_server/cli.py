"""The ``edge-server`` console entry: ``serve`` (uvicorn) and ``enroll`` (a vehicle's key).

``serve`` has one option per :class:`~edge_server.settings.EdgeSettings` field, generated from
the settings model so the two never drift (``--max-skew 0.1`` sets ``max_skew``; lists are
comma-separated); options override the ``FCOOPER_EDGE_*`` environment. The model and the keys
are loaded before uvicorn starts, so a bad weights file, a memory budget that does not fit or a
missing keys directory is one readable line, not a startup traceback.

Errors: every :class:`~fcooper.errors.FCooperError`, invalid setting or OS error becomes one
line on stderr and exit code 1 (here, and only here); usage errors exit 2 (click's convention).
"""

from __future__ import annotations

import inspect
import logging
import os
import sys
import typing
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import ValidationError

from edge_server.settings import EdgeSettings, load_settings
from fcooper.cli import version_option
from fcooper.errors import FCooperError

__all__ = ["app", "main"]

app = typer.Typer(
    name="edge-server",
    help="The F-Cooper edge: vehicles upload signed LiDAR features, the edge fuses each with "
    "its capture slot's neighbours and answers with 3D boxes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(version: Annotated[bool, version_option("edge-server")] = False) -> None:
    """The edge's command line (the commands below)."""


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


_METAVARS = {
    "kinds": "LIST",
    "compressions": "LIST",
    "dtypes": "LIST",
    "pose_gate": "M,DEG",
    "area_origin": "X,Y",
}
_TYPES = {int: "INT", float: "FLOAT", Path: "PATH", str: "TEXT"}


def _metavar(name: str) -> str:
    annotation = EdgeSettings.model_fields[name].annotation
    types = typing.get_args(annotation) or (annotation,)  # X | None -> (X, NoneType)
    return _METAVARS.get(name) or next((_TYPES[t] for t in types if t in _TYPES), "TEXT")


def _option(name: str) -> inspect.Parameter:
    info = EdgeSettings.model_fields[name]
    default = "derived from the model" if info.default is None else info.default
    if info.default_factory is not None:
        default = "shipped lite weights"
    help_text = f"{info.description} (env FCOOPER_EDGE_{name.upper()}; default {default})"
    if info.annotation is bool:
        option = typer.Option(f"{_flag(name)}/--no-{name.replace('_', '-')}", help=help_text)
        annotation: Any = Annotated[bool | None, option]
    else:
        option = typer.Option(_flag(name), help=help_text, metavar=_metavar(name))
        annotation = Annotated[str | None, option]
    return inspect.Parameter(
        name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=annotation
    )


def serve(config: Path | None = None, **options: Any) -> None:
    """Serve the edge with uvicorn (options override the FCOOPER_EDGE_* environment, which
    overrides the --config file)."""
    settings = load_settings(config, **options)
    # Only now torch and the app: a bad option is refused in a fraction of a second.
    import uvicorn

    from edge_server.app import create_app
    from edge_server.auth import KeyRing
    from edge_server.model import load_model
    from edge_server.protocol import guarded_h11

    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    if not settings.allow_unsigned:
        KeyRing(settings.keys_dir)
    model = load_model(settings)
    _open_files(settings.max_connections)
    uvicorn.run(
        create_app(settings, model=model),
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level.lower(),
        # h11, not httptools: it caps what a request line and headers may buffer (an endless
        # header or URL is refused past header_bytes, never memory or a stalled loop), and
        # edge_server.protocol gives the headers a deadline
        http=guarded_h11(settings.header_timeout),
        h11_max_incomplete_event_size=settings.header_bytes,
        limit_concurrency=settings.max_connections,
        timeout_keep_alive=5,
    )


def _open_files(connections: int) -> None:
    """Raise the soft limit on open files to the hard one: ``max_connections`` sockets plus
    the edge's own files must fit, or accept() fails before uvicorn can answer 503."""
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = hard if hard != resource.RLIM_INFINITY else max(soft, 4 * connections)
    if soft != resource.RLIM_INFINITY and soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


_CONFIG = inspect.Parameter(
    "config",
    inspect.Parameter.KEYWORD_ONLY,
    default=None,
    annotation=Annotated[
        Path | None,
        typer.Option(
            envvar="FCOOPER_EDGE_CONFIG",
            help="A TOML file of settings (keys: the options' names with underscores, "
            "slot_wait = 0.3); the environment and the options override it (env "
            "FCOOPER_EDGE_CONFIG; default none).",
            metavar="PATH",
            show_envvar=False,
        ),
    ],
)
_params = [_CONFIG, *(_option(name) for name in EdgeSettings.model_fields)]
serve.__signature__ = inspect.Signature(_params)  # type: ignore[attr-defined]
serve.__annotations__ = {p.name: p.annotation for p in _params} | {"return": None}
app.command()(serve)


@app.command()
def enroll(
    vehicle_id: Annotated[str, typer.Argument(help="The vehicle's id, [A-Za-z0-9_.-]{1,64}.")],
    keyfile: Annotated[Path, typer.Argument(help="Its PEM public key (vehicle-client keygen).")],
    keys_dir: Annotated[
        Path | None,
        typer.Option(help="Where the edge reads keys (default: $FCOOPER_EDGE_KEYS_DIR)."),
    ] = None,
) -> None:
    """Enrol a vehicle's public key: the edge then accepts frames it signs (no restart)."""
    from edge_server.auth import enroll as enroll_key

    target = keys_dir or os.environ.get("FCOOPER_EDGE_KEYS_DIR")
    if not target:
        raise FCooperError("--keys-dir is required (or set FCOOPER_EDGE_KEYS_DIR)")
    path = enroll_key(Path(target), vehicle_id, keyfile)
    typer.echo(f"enrolled {vehicle_id}: {path}")


def _validation_line(exc: ValidationError) -> str:
    first = exc.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    where = f"{_flag(loc)} (FCOOPER_EDGE_{loc.upper()})" if loc else "settings"
    return f"{where}: {first['msg'].removeprefix('Value error, ')}"


def main() -> None:
    """Console entry: run the app, turning our errors into one line and exit code 1."""
    try:
        app()
    except ValidationError as exc:
        print(f"error: {_validation_line(exc)}", file=sys.stderr)
        sys.exit(1)
    except (FCooperError, OSError) as exc:
        # One line, even when a library's message below ours spans several (torch.load's).
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
