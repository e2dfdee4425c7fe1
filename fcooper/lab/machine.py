"""What machine a measurement ran on, how it is timed, and how benchmark results are written."""

from __future__ import annotations

import argparse
import json
import math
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
from fcooper.heap import retain_freed_memory

__all__ = [
    "StepLog",
    "benchmark_options",
    "cell",
    "conv_gflops",
    "host_line",
    "machine_info",
    "median_ms",
    "run_benchmark",
    "write_results",
]


def _cpu_model() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def conv_gflops(repeats: int = 7) -> float:
    """This host's speed on the detector's kind of work, to compare timings across hosts that
    report the same CPU name: GFLOP/s of one thread on a 3 x 3 Conv2d, 64 -> 64 channels over
    a 64 x 64 map (the ``lite`` RPN's first block), median of ``repeats``. Two "AMD EPYC"
    session boxes differed by about 30 % on every stage."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        g = torch.Generator().manual_seed(0)  # not the global RNG: a benchmark's draws stay
        x, w = torch.rand(1, 64, 64, 64, generator=g), torch.rand(64, 64, 3, 3, generator=g)
        with torch.inference_mode():
            ms = median_ms(lambda: torch.nn.functional.conv2d(x, w, padding=1), repeats, 2)
    finally:
        torch.set_num_threads(threads)
    flop = 2 * 64 * 64 * 9 * 64 * 64
    return flop / (ms * 1e-3) / 1e9


def machine_info() -> dict[str, str | int | float]:
    """CPU model, usable cores, torch threads, OS and library versions, and the host's speed
    (:func:`conv_gflops`, under ``conv_gflops``)."""
    cores = (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 0
    )
    info: dict[str, str | int | float] = {
        "cpu": _cpu_model(),
        "cores": cores,
        "torch_threads": torch.get_num_threads(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "torch": torch.__version__,
        "conv_gflops": round(conv_gflops(), 1),
    }
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


def host_line(info: dict[str, Any]) -> str:
    """``Machine: AMD EPYC, 2 cores (one thread: 38 GFLOP/s on a 3x3 conv), torch 2.13.0+cpu``
    for a results file's text, from :func:`machine_info`."""
    speed = ""
    if "conv_gflops" in info:  # results written before it was recorded have none
        speed = f" (one thread: {info['conv_gflops']:g} GFLOP/s on a 3x3 conv)"
    return f"Machine: {info['cpu']}, {info['cores']} cores{speed}, torch {info['torch']}"


def cell(value: float, spec: str) -> str:
    """A results table's cell: ``value`` formatted by ``spec`` (e.g. ``".0%"``), ``-`` for NaN
    (nothing to show)."""
    return "-" if math.isnan(value) else format(value, spec)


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
    """Parse a benchmark script's command line: ``--out`` (the results *directory*) and one
    ``--<knob>`` per keyword, typed and defaulted by its value (a ``bool`` knob is a switch,
    ``False`` unless given).

    ``out`` is the script's results path without suffix, e.g. ``benchmarks/results/table1``
    (found from the script's ``__file__``, not the current directory): its parent is the
    default directory and its name the results' name. The defaults are the full-size run that
    writes benchmarks/results/; the smoke tests run the same script tiny. Returns an
    ``argparse.Namespace`` (attributes named after the knobs, and ``out``: the chosen directory
    joined with the results' name, so ``--out /tmp/t1`` writes ``/tmp/t1/table1.md``)."""
    name = out.name
    parser = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=out.parent.absolute(),
        metavar="DIR",
        help=f"directory for the results: {name}.md, {name}.json and any plots, created if "
        "missing (default: %(default)s)",
    )
    for key, default in knobs.items():
        if isinstance(default, bool):  # a switch, off unless given
            parser.add_argument(f"--{key.replace('_', '-')}", action="store_true")
            continue
        parser.add_argument(
            f"--{key.replace('_', '-')}",
            type=type(default),
            default=default,
            metavar=type(default).__name__.upper().replace("POSIX", ""),
            help="default: %(default)s",
        )
    args = parser.parse_args()
    args.out = args.out / name
    return args


class StepLog:
    """Progress of a long benchmark as plain lines on stderr (stdout keeps the markdown), e.g.
    ``table1   12 s  detect vff 40/120``; readable in a log file as on a terminal.

    ``log(stage)`` prints one line; ``log(stage, done, total)`` prints a count, at most every
    ``interval_s`` seconds per stage but always its first and last. :meth:`counter` gives a
    ``(done, total)`` callback for one stage, the shape the library's ``progress`` takes.
    """

    def __init__(self, name: str, interval_s: float = 5.0) -> None:
        self.name = name
        self.interval_s = interval_s
        self.start = time.perf_counter()
        self._last: dict[str, float] = {}

    def __call__(self, stage: str, done: int | None = None, total: int | None = None) -> None:
        now = time.perf_counter()
        if done is not None:
            last = self._last.get(stage)
            final = total is not None and done >= total
            if last is not None and not final and now - last < self.interval_s:
                return
            self._last[stage] = now
            stage = f"{stage} {done}/{total}" if total is not None else f"{stage} {done}"
        print(f"{self.name} {now - self.start:6.0f} s  {stage}", file=sys.stderr, flush=True)

    def counter(self, stage: str) -> Callable[[int, int], None]:
        """A ``progress(done, total)`` callback reporting ``stage``."""
        return lambda done, total: self(stage, done, total)


def run_benchmark(main: Callable[[], None]) -> None:
    """Run a benchmark script's ``main``; a bad input (weights file, preset, data directory)
    exits with status 1 and one line naming it instead of a traceback. The heap keeps freed
    tensor memory, as in the edge and the vehicle client (:mod:`fcooper.heap`)."""
    retain_freed_memory()
    try:
        main()
    except (FCooperError, OSError) as exc:
        sys.exit(f"{Path(sys.argv[0]).name}: error: {exc}")
