"""The multi-vehicle LiDAR simulator: the paper's three scenarios (§4.2) rendered by Embree,
and a corridor of dozens of connected cars (the load of area fusion; no dataset trains on it).

High level (what ``fcooper simulate`` calls)::

    summary = simulate(SimConfig(scenario="parking-lot", vehicles=3, lidar="vlp16"), Path("out"))

Lower level, for training on scenes generated on the fly::

    scenario = build_scenario(config)                 # layout, traffic, fleet
    world = scenario.world_at(t)                      # meshes + labelled boxes at time t
    result = scan(world, VLP16, scenario.lidar_pose("car0", t), rng, exclude="car0")
    for index, frames, labels in simulate_frames(config): ...

Conventions: connected vehicles are ``car0`` .. ``car{n-1}`` and their label id is their
vehicle id; other labelled objects are ``obj0000``, ``obj0001``, ... (stable across a scene's
frames); classes are ``car``, ``van``, ``truck``; ``Label.points`` counts each vehicle's LiDAR
returns on the object and leaves out vehicles with none. Seeds of the splits: :mod:`.splits`.

Modules, top down: ``config`` (what to simulate), ``simulate`` (the run loop), ``scenarios``
(config -> scenario), ``scenario`` (a scene over time), ``roads`` and ``parking`` (the paper's
scenes), ``corridor`` (the many-vehicle street), ``streets`` (layout helpers), ``traffic``
(moving and parked vehicles), ``vehicles`` and ``meshes`` (shapes), ``scenery`` (unlabelled
props), ``world`` (a scene at one instant), ``lidar`` (sensor models), ``scan`` and ``raycast``
(Embree ray casting), ``splits`` (seeds).
"""

from fcooper.sim.config import (
    ALL_SCENARIOS,
    EXTRA_SCENARIOS,
    LIDARS,
    SCENARIOS,
    SIM_VERSION,
    TRAIN_EXTRA_SCENARIOS,
    SimConfig,
)
from fcooper.sim.lidar import HDL64, VLP16, LidarModel, lidar_model
from fcooper.sim.raycast import RayCaster
from fcooper.sim.scan import Scan, scan
from fcooper.sim.scenario import LABEL_RADIUS_M, Scenario
from fcooper.sim.scenarios import build_scenario
from fcooper.sim.simulate import SimSummary, simulate, simulate_frames
from fcooper.sim.splits import SPLITS, split_seeds
from fcooper.sim.vehicles import VEHICLE_CLASSES, VehicleShape, sample_vehicle
from fcooper.sim.world import Layer, World, WorldObject, place_vehicle

__all__ = [
    "ALL_SCENARIOS",
    "EXTRA_SCENARIOS",
    "HDL64",
    "LABEL_RADIUS_M",
    "LIDARS",
    "SCENARIOS",
    "SIM_VERSION",
    "SPLITS",
    "TRAIN_EXTRA_SCENARIOS",
    "VEHICLE_CLASSES",
    "VLP16",
    "Layer",
    "LidarModel",
    "RayCaster",
    "Scan",
    "Scenario",
    "SimConfig",
    "SimSummary",
    "VehicleShape",
    "World",
    "WorldObject",
    "build_scenario",
    "lidar_model",
    "place_vehicle",
    "sample_vehicle",
    "scan",
    "simulate",
    "simulate_frames",
    "split_seeds",
]
