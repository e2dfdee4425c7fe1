"""Fixed, disjoint seed ranges for the train / val / test splits (docs/evaluation.md).

=========  ================  =======
split      seeds             scenes
=========  ================  =======
``train``  0 .. 9999         10000
``val``    10000 .. 10099    100
``test``   20000 .. 20199    200
=========  ================  =======

A scene is ``(scenario, seed)``: every scenario uses the same seed ranges, and a seed decides
the layout, the traffic and the noise (:mod:`fcooper.sim.simulate`). The datasets of the
splits hold the paper's scenarios (:data:`~fcooper.sim.config.SCENARIOS`) only, so nothing
trains on a corridor; a corridor's seed is in a split by the same ranges (seed 20000: a test
scene). The gap between the ranges
leaves room to grow ``val`` without touching ``test``. The test split is fixed: never change
these numbers once results have been reported on it.
"""

from __future__ import annotations

from fcooper.errors import ConfigError

__all__ = ["SPLITS", "split_of", "split_seeds"]

SPLITS: dict[str, range] = {
    "train": range(0, 10_000),
    "val": range(10_000, 10_100),
    "test": range(20_000, 20_200),
}


def split_seeds(split: str) -> range:
    """The seeds of ``split`` (``"train"``, ``"val"`` or ``"test"``)."""
    try:
        return SPLITS[split]
    except KeyError:
        raise ConfigError(f"split must be one of {', '.join(SPLITS)}, got {split!r}") from None


def split_of(seed: int) -> str | None:
    """The split ``seed`` belongs to, or ``None`` for seeds outside every split."""
    return next((name for name, seeds in SPLITS.items() if seed in seeds), None)
