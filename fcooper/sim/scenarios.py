"""Build a :class:`~fcooper.sim.scenario.Scenario` from a :class:`~fcooper.sim.config.SimConfig`.

The layout (roads, buildings, traffic, the fleet's lanes) is drawn from one random stream
seeded by ``(seed, scenario)``, so the same config always gives the same scene and different
seeds give different ones. The scenario enters as its index in
:data:`~fcooper.sim.config.ALL_SCENARIOS`: the paper's three are 0-2, the corridor 3 and the
residential street 4, so adding a scenario changes no earlier one's scenes. Per-frame noise
uses other streams (:mod:`fcooper.sim.simulate`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fcooper.sim.config import ALL_SCENARIOS, SimConfig
from fcooper.sim.corridor import corridor, residential
from fcooper.sim.parking import parking_lot
from fcooper.sim.roads import intersection, multi_lane
from fcooper.sim.scenario import Scenario

__all__ = ["LAYOUT_STREAM", "build_scenario"]

#: First word after the seed in the layout stream's SeedSequence entropy.
LAYOUT_STREAM = 0

_BUILDERS: dict[str, Callable[[SimConfig, np.random.Generator], Scenario]] = {
    "multi-lane": multi_lane,
    "intersection": intersection,
    "parking-lot": parking_lot,
    "corridor": corridor,
    "residential": residential,
}


def build_scenario(config: SimConfig) -> Scenario:
    """The scene ``config`` describes: props, traffic and connected vehicles over its duration."""
    entropy = [config.seed, LAYOUT_STREAM, ALL_SCENARIOS.index(config.scenario)]
    rng = np.random.default_rng(np.random.SeedSequence(entropy))
    return _BUILDERS[config.scenario](config, rng)
