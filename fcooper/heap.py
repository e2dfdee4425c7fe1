"""Keep freed tensor memory in the process heap: a warm detector pass then hardly page-faults.

glibc serves a large allocation from fresh ``mmap`` pages (above ``M_MMAP_THRESHOLD``: 128 kB
at start, raised as such blocks are freed, up to 32 MB) and hands free memory at the top of the
heap back to the kernel (above ``M_TRIM_THRESHOLD``, twice the mmap threshold once that moves).
A detector pass allocates and frees dense maps of a few MB each (the middle layers' grid and
the RPN's maps: 4 MB each in ``lite``), so in a long-running process the kernel zero-fills the
same pages again on every request: about 3000 page faults per VFF fusion, which took the
VLP-16 middle layers from 9 to 20 ms on one thread of the 2-core AMD EPYC box
(benchmarks/edge_speed.py), depending only on what the heap had been through before.

:func:`retain_freed_memory` raises both thresholds, once, at the start of a process that runs
the detector (the edge server, the vehicle client, the timing benchmarks). The heap then keeps
about the peak of one pass, memory the process held anyway (the edge's
:func:`~edge_server.model.memory_budget` counts it); allocations above 32 MB (the ``paper``
preset's grids) are still mapped and unmapped each time.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "retain_freed_memory"]

log = logging.getLogger(__name__)

#: Blocks up to this size come from the heap (glibc's largest allowed value on 64-bit).
MMAP_THRESHOLD = 32 << 20
#: Free memory at the top of the heap is returned to the kernel only beyond this.
TRIM_THRESHOLD = 512 << 20

_M_TRIM_THRESHOLD = -1  # mallopt parameters, glibc's malloc.h
_M_MMAP_THRESHOLD = -3


def retain_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (:data:`MMAP_THRESHOLD`, :data:`TRIM_THRESHOLD`)
    for this process. True if both took; False where the C library has no ``mallopt`` (musl,
    macOS) or refused, which changes nothing but speed."""
    name = ctypes.util.find_library("c")
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError, TypeError):
        log.debug("no mallopt in the C library (%s): heap thresholds left as they are", name)
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    ok = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )
    if not ok:
        log.debug("mallopt refused the heap thresholds: left as they are")
    return ok
