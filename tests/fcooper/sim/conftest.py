"""Fixtures for the simulator tests: hand-built worlds and a noise-free sensor."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import numpy as np
import pytest

from fcooper.sim import HDL64, VLP16, LidarModel, World, WorldObject
from fcooper.sim.meshes import MeshPart
from fcooper.sim.scenery import ground

MakeWorld = Callable[..., World]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(11)


def _exact(sensor: LidarModel) -> LidarModel:
    """``sensor`` without range noise, ray drop or intensity noise: every hit returns, where
    geometry says (see-through surfaces still pass rays: that is geometry too)."""
    return dataclasses.replace(
        sensor,
        range_sigma_m=0.0,
        range_sigma_per_m=0.0,
        beam_divergence_rad=0.0,
        min_signal=0.0,
        dropout=0.0,
        intensity_sigma=0.0,
    )


@pytest.fixture
def exact_vlp16() -> LidarModel:
    """A noise-free VLP-16 (see :func:`_exact`)."""
    return _exact(VLP16)


@pytest.fixture
def exact_hdl64() -> LidarModel:
    """A noise-free HDL-64E (see :func:`_exact`); its low beams see the ego car's roof."""
    return _exact(HDL64)


@pytest.fixture
def make_world() -> MakeWorld:
    """``make_world(objects, scenery=())``: a 400 m x 400 m ground plane plus the given parts."""

    def make(objects: Sequence[WorldObject] = (), scenery: Sequence[MeshPart] = ()) -> World:
        parts = [ground(-200.0, 200.0, -200.0, 200.0).mesh, *scenery]
        return World.assemble(0.0, parts, list(objects))

    return make
