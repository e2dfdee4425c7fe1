"""The area pass in processes of their own (``inference_process``; off by default).

A slot's pass is numpy and Python between its torch kernels (placing 100 uploads' voxels,
NMS, each vehicle's answer): in the server's process it holds the interpreter lock for most of
its time, against the event loop that reads uploads and the threads that verify and decode
them. At 100 corridor cars on the 2-core box the pass cost 385 ms in the service against 278 ms
alone, the server used 0.77 of its 2 cores, and a busy minute left uploads seconds in the
sockets before the handler saw them (benchmarks/results/load.md). In a process of its own the
pass has its own interpreter and the two sides run at once.

:class:`AreaProcess` keeps ``inference_workers`` spawned processes (spawned, not forked: a
forked child would inherit torch's thread pools mid-state), each with the edge's weights
loaded once, on ``torch_threads`` threads. An inference worker thread of the service
(:class:`~edge_server.inference.InferencePool`) still owns the job: it takes the slot's frames
when it starts (uploads that come while it waits still join), sends them to a process and
waits for the :class:`~fcooper.area.AreaResult`, the interpreter lock released. The frames go
as they were decoded (numpy arrays, pickled: about 4 MB for 100 uploads); the result comes
back small. A process that dies (killed, out of memory) is started again and its pass answers
503 with a Retry-After, never 500.

Measured on the 2-core box with the load generator on the same cores (two A/B runs at 100
cars, the host's speed moving 2x between them): no gain shown there (p50 522 / p99 977 ms
in the server's process in a fast minute, 638 / 1675 ms in its own in a slower one; the other
pair saturated both ways): the pass's process, the decoding and the load generator then
compete for the same two cores. It is meant for an
edge with cores to spare, and for ``inference_workers`` > 1 (passes of two groups at once).
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
from collections.abc import Collection, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from edge_server.errors import SaturatedError
from fcooper.area import Area, AreaResult, fuse_area
from fcooper.codec import WireFrame
from fcooper.edge import FusionSettings
from fcooper.model import Detector

__all__ = ["AreaProcess"]

log = logging.getLogger(__name__)

_RESTART_RETRY_S = 2.0  # Retry-After of a pass whose process died (a new one loads meanwhile)
_DETECTOR: Detector | None = None  # in a child: the detector its passes run on


def _start_child(weights: str, precision: str, threads: int) -> None:
    """A child's initialiser: the weights, once; Ctrl-C is the parent's to handle."""
    global _DETECTOR
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import torch

    from fcooper.heap import retain_freed_memory
    from fcooper.model.weights import load_detector

    retain_freed_memory()
    torch.set_num_threads(threads)
    _DETECTOR = load_detector(weights, precision=precision).detector


def _ready() -> str:
    assert _DETECTOR is not None
    return _DETECTOR.rpn.precision


def _area_pass(
    frames: list[WireFrame],
    area: Area,
    settings: FusionSettings,
    model: str,
    focus: set[str] | None,
) -> AreaResult:
    """In a child: :func:`fcooper.area.fuse_area`. An error comes back as a RuntimeError
    naming it (the edge's own error types need not pickle)."""
    assert _DETECTOR is not None
    try:
        return fuse_area(_DETECTOR, frames, area, settings, model=model, focus=focus)
    except Exception as exc:
        raise RuntimeError(f"area pass: {type(exc).__name__}: {exc}") from None


class AreaProcess:
    """``workers`` processes that run area passes with the weights at ``weights``."""

    def __init__(self, weights: Path, precision: str, threads: int, workers: int = 1) -> None:
        self._args = (str(weights), precision, threads)
        self._workers = workers
        self._lock = threading.Lock()
        self._pool = self._start()

    def _start(self) -> ProcessPoolExecutor:
        pool = ProcessPoolExecutor(
            self._workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_start_child,
            initargs=self._args,
        )
        # Up with its weights before the edge says it is ready (a process is started per job
        # queued until there are ``workers``: the first one here, the others on demand).
        log.info("area pass process ready: RPN in %s", pool.submit(_ready).result())
        return pool

    def run(
        self,
        frames: Sequence[WireFrame],
        area: Area,
        settings: FusionSettings,
        model: str,
        focus: Collection[str] | None = None,
    ) -> AreaResult:
        """One pass, from an inference worker thread (blocking, the interpreter lock free).

        Raises: :class:`~edge_server.errors.SaturatedError` (503) when the process died
        (another is started)."""
        pool = self._pool
        chosen = None if focus is None else set(focus)
        try:
            return pool.submit(_area_pass, list(frames), area, settings, model, chosen).result()
        except BrokenProcessPool:
            with self._lock:
                if self._pool is pool:  # the first worker to find it broken starts another
                    log.error("the area pass process died; starting another")
                    self._pool = self._start()
            raise SaturatedError("the area pass process restarted", _RESTART_RETRY_S) from None

    @property
    def pids(self) -> list[int]:
        """The processes' ids (those started so far)."""
        return sorted(self._pool._processes or ())

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
