"""Suite-wide settings.

Tests use one torch thread: the models they run are small, and on a 2-core machine shared with
the subprocesses some tests start, OpenMP's spinning threads made steps 10-20x slower.
"""

from __future__ import annotations

import os

import torch
from hypothesis import settings

torch.set_num_threads(1)

# CI runs the property tests on a fixed set of examples (a red build must be reproducible);
# elsewhere hypothesis keeps exploring new ones.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
