"""fcooper.heap: with the heap keeping freed memory, warm detector passes hardly page-fault.

Counted in a fresh interpreter (the thresholds are process-wide and the count depends on what
the heap went through before): minor page faults of the lite detector's middle layers, RPN and
post-processing over a VLP-16-sized voxel table, in the ten passes after four warm-up
ones. Without ``retain_freed_memory`` glibc faults in 1000-4000 pages (4 kB) every pass here: the
maps' pages go back to the kernel between passes and are zero-filled again. With it, a map of
4 MB (1024 pages) now and then still lands on fresh pages.
"""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

PASSES = """
import resource, sys, torch
from fcooper.heap import retain_freed_memory
from fcooper.model import Detector
from fcooper.model.config import get_preset
from fcooper.model.detector import VoxelFeatures

retained = sys.argv[1] == "retain" and retain_freed_memory()
torch.manual_seed(0)
torch.set_num_threads(1)
det = Detector(get_preset("lite")).eval()
nx, ny, nz = det.config.grid.grid_size
g = torch.Generator().manual_seed(0)
keys = torch.randperm(nx * ny * nz, generator=g)[:2000].sort().values
coords = torch.stack([keys % nx, (keys // nx) % ny, keys // (nx * ny)], 1)
table = VoxelFeatures(coords, keys, torch.rand(2000, det.config.voxel_channels, generator=g))
faults = []
with torch.inference_mode():
    for _ in range(14):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        det.postprocess(*det.rpn_outputs(det.spatial_features([table])))
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(retained, sum(faults[4:]))
"""


def _warm_faults(mode: str) -> tuple[bool, int]:
    result = subprocess.run(
        [sys.executable, "-c", PASSES, mode], capture_output=True, text=True, check=True
    )
    retained, faults = result.stdout.split()
    return retained == "True", int(faults)


@pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's mallopt"
)
def test_warm_passes_hardly_page_fault_once_the_heap_retains_freed_memory() -> None:
    retained, faults = _warm_faults("retain")
    assert retained  # both thresholds took
    assert faults <= 3 * 1024, f"{faults} page faults in 10 warm passes"
    _, default = _warm_faults("default")
    assert default > 2 * faults, (default, faults)  # what it saves against glibc's default
