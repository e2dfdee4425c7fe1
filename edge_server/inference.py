"""Fusion and detection off the event loop, behind a bounded queue.

torch runs in a small pool of threads (``inference_workers``; torch releases the GIL in its
kernels) so the event loop keeps answering ``/healthz`` and reading uploads while a fusion
runs. At most ``queue_size`` jobs wait for a worker; one more is refused at once with
:class:`~edge_server.errors.SaturatedError` (503 + Retry-After) instead of letting every
vehicle's latency grow without bound. Background jobs (re-fusions for late neighbours) run on
one spare thread of their own, one at a time, and only start when no upload waits for a
worker: they never take a vehicle's place, and an upload that comes while one runs does not
queue behind it (measured with uploads spread over the second, 3 vehicles: 50 re-fusions for
60 answers, and on the shared worker they put up to one fusion, ~70 ms, of queueing in front of
a third of the answers).

Why one worker (the default), measured on the 2-core CPU machine with lite VFF fusions of 2
neighbours in bursts of 12 (one capture slot), median of 4 bursts: 1 worker x 1 torch thread
18.6 fusions/s at 51 ms each; 1 x 2 threads 14.8/s, 62 ms; 2 workers x 1 thread 18.3/s at
106 ms each (two fusions share the two cores: no more throughput, twice the latency). SFF:
11.0/s, 9.6/s, 10.1/s. No micro-batching either: batching the receivers of a slot through
the middle layers and the RPN was slower than running them one by one (B=2: middle 26 ms as
2 x B=1 vs 66 ms batched, RPN 68 vs 86 ms; B=4: 65 vs 114 ms and 140 vs 131 ms), since on
CPU the convolutions are already compute-bound at batch 1 and the dense scatter grows with B.
(The machine was shared with other jobs, load average 2-3: figures are indicative.)

Saturation is also judged in time, not only in places: the pool keeps a moving average of
what one job costs, and :meth:`InferencePool.check_backlog` refuses a new frame (503 with a
Retry-After of the expected drain time) when the requests already admitted would keep it from
a worker longer than ``max_wait`` seconds. On 2 cores one VFF fusion costs ~50-70 ms, so a slot
of 10 vehicles uploading at once is ~0.6 s of work: the 9th-10th would otherwise be answered
after the answer has stopped being useful (the vehicle's next frame is a second behind), and
every later request would queue behind them. ``max_wait = 0`` leaves only ``queue_size``.

A job whose caller went away (client disconnect) still runs to the end: torch cannot be
interrupted mid-kernel, and the worker's count stays right.
"""

from __future__ import annotations

import asyncio
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

from edge_server.errors import SaturatedError

__all__ = ["InferencePool"]

T = TypeVar("T")
_SMOOTH = 0.2  # weight of the newest job in the moving average of a job's run time
# A background job: called when a worker is free, it returns the job to run (None: nothing to
# do any more); the outcome (result and seconds queued, or the exception) goes to ``Done``.
Start = Callable[[], Callable[[], Any] | None]
Done = Callable[[tuple[Any, float] | BaseException], None]


class InferencePool:
    """``workers`` threads, ``queue_size`` waiting jobs at most; used from the event loop."""

    def __init__(
        self, workers: int, queue_size: int, retry_after: float = 1.0, max_wait: float = 0.0
    ) -> None:
        self.workers = workers
        self.queue_size = queue_size
        self.max_wait = max_wait
        self._retry_after = retry_after
        self.job_seconds: float | None = None  # moving average of one job's run time
        self._executor = ThreadPoolExecutor(workers, thread_name_prefix="fcooper-infer")
        self._spare = ThreadPoolExecutor(1, thread_name_prefix="fcooper-refuse")
        # The background job running on the spare thread (held: the loop keeps weak refs).
        self._spare_task: asyncio.Future[None] | None = None
        self._pending = 0  # submitted and not finished (running + waiting)
        # key -> (start, done, when first asked for)
        self._background: OrderedDict[str, tuple[Start, Done, float]] = OrderedDict()

    @property
    def depth(self) -> int:
        """Jobs waiting for a worker."""
        return max(0, self._pending - self.workers)

    @property
    def full(self) -> bool:
        return self._pending >= self.workers + self.queue_size

    def check(self) -> None:
        """Raise :class:`SaturatedError` if a job submitted now would be refused."""
        if self.full:
            raise SaturatedError(
                f"inference queue full ({self.queue_size} waiting, {self.workers} running)",
                self._retry_after,
            )

    def expected_wait(self, ahead: int) -> float:
        """Seconds a job would wait for a worker behind ``ahead`` jobs (running or to come),
        from the moving average of a job's run time (0 before the first job)."""
        if self.job_seconds is None:
            return 0.0
        return max(0, ahead - self.workers + 1) * self.job_seconds / self.workers

    def check_backlog(self, ahead: int) -> None:
        """Raise :class:`SaturatedError` if a job behind ``ahead`` others would wait more than
        ``max_wait`` seconds (never when ``max_wait`` is 0)."""
        wait = self.expected_wait(ahead)
        if self.max_wait > 0 and wait > self.max_wait:
            raise SaturatedError(
                f"{ahead} frames ahead: about {wait:.2f} s before a worker is free "
                f"(max {self.max_wait:g} s)",
                wait,
            )

    async def run(self, job: Callable[[], T]) -> tuple[T, float]:
        """Run ``job`` on a worker: its result and the seconds it waited for one."""
        self.check()
        return await self._submit(job)

    def background(self, key: str, start: Start, done: Done) -> None:
        """Run a job on the spare thread when it is free and no upload waits for a worker,
        once per ``key`` however often it is asked for before it starts (so at most one entry
        per key is ever queued)."""
        asked = self._background.pop(key, (None, None, time.perf_counter()))[2]
        self._background[key] = (start, done, asked)
        self._kick()

    def _kick(self) -> None:
        while self._background and self._spare_task is None and self.depth == 0:
            _, (start, done, asked) = self._background.popitem(last=False)
            job = start()
            if job is not None:
                self._spare_task = asyncio.ensure_future(self._spare_run(job, asked, done))

    async def _spare_run(self, job: Callable[[], Any], asked: float, done: Done) -> None:
        """``job`` on the spare thread; ``done`` gets its result and the seconds since it was
        asked for (or the exception) before the next background job may start, so that one
        sees what this one left."""
        waited = time.perf_counter() - asked
        try:
            result = await asyncio.get_running_loop().run_in_executor(self._spare, job)
        except Exception as exc:
            done(exc)
        else:
            done((result, waited))
        finally:
            self._spare_task = None
            self._kick()

    async def _submit(self, job: Callable[[], T]) -> tuple[T, float]:
        submitted = time.perf_counter()
        started: list[float] = []

        def timed() -> T:
            started.append(time.perf_counter())
            try:
                return job()
            finally:
                self._record(time.perf_counter() - started[0])

        self._pending += 1
        future = asyncio.get_running_loop().run_in_executor(self._executor, timed)
        future.add_done_callback(self._done)
        # shield: a cancelled caller leaves the job (and the count in _done) to finish.
        result = await asyncio.shield(future)
        return result, started[0] - submitted

    def _record(self, seconds: float) -> None:
        # From a worker thread: one float assignment, atomic under the GIL.
        average = self.job_seconds
        self.job_seconds = seconds if average is None else average + _SMOOTH * (seconds - average)

    def _done(self, _: object) -> None:
        self._pending -= 1
        self._kick()

    def shutdown(self) -> None:
        self._background.clear()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self._spare.shutdown(wait=True, cancel_futures=True)
