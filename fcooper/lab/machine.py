"""What machine a measurement ran on, how it is timed, and how benchmark results are written."""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from fcooper.errors import FCooperError

__all__ = ["benchmark_options", "machine_info", "median_ms", "run_benchmark", "write_results"]


def _cpu_model() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def machine_info() -> dict[str, str | int]:
    """CPU model, usable cores, torch threads, OS and library versions."""
    cores = (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 0
    )
    info: dict[str, str | int] = {
        "cpu": _cpu_model(),
        "cores": cores,
        "torch_threads": torch.get_num_threads(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "torch": torch.__version__,
    }
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``repeats`` runs after ``warmup``."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def write_results(out: Path, payload: dict[str, Any], markdown: list[str]) -> list[Path]:
    """Write ``OUT.json`` (``payload`` plus ``machine`` when absent) and ``OUT.md``; print the
    markdown. The one writer of every benchmark's results."""
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"machine": machine_info(), **payload}
    js, md = out.with_suffix(".json"), out.with_suffix(".md")
    js.write_text(json.dumps(payload, indent=1) + "\n")
    md.write_text("\n".join(markdown) + "\n")
    print("\n".join(markdown))
    return [js, md]


def benchmark_options(doc: str | None, out: Path, **knobs: int | float | str | Path) -> Any:
    """Parse a benchmark script's command line: ``--out`` (results path without suffix) and one
    ``--<knob>`` per keyword, typed and defaulted by its value. The defaults are the full-size
    run that writes benchmarks/results/; the smoke tests run the same script tiny. Returns an
    ``argparse.Namespace`` (attributes named after the knobs, and ``out``)."""
    parser = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--out", type=Path, default=out, help="results path without suffix (default: %(default)s)"
    )
    for name, default in knobs.items():
        parser.add_argument(
            f"--{name.replace('_', '-')}",
            type=type(default),
            default=default,
            metavar=type(default).__name__.upper().replace("POSIX", ""),
            help="default: %(default)s",
        )
    return parser.parse_args()


def run_benchmark(main: Callable[[], None]) -> None:
    """Run a benchmark script's ``main``; a bad input (weights file, preset, data directory)
    exits with status 1 and one line naming it instead of a traceback."""
    try:
        main()
    except (FCooperError, OSError) as exc:
        sys.exit(f"{Path(sys.argv[0]).name}: error: {exc}")
