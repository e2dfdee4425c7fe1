"""Vehicle meshes: car-shaped, sized as documented, enclosed tightly by their boxes."""

from __future__ import annotations

import numpy as np
import pytest

from fcooper.geometry import points_in_boxes
from fcooper.sim import VEHICLE_CLASSES, World, place_vehicle, sample_vehicle

_RANGES = {  # the module docstring's
    "car": ((3.3, 5.5), (1.5, 2.1), (1.3, 2.0)),
    "van": ((4.5, 5.6), (1.85, 2.1), (1.85, 2.5)),
    "truck": ((8.0, 12.0), (2.4, 2.6), (3.0, 3.6)),
}


@pytest.mark.parametrize("cls", VEHICLE_CLASSES)
def test_sizes_and_tight_boxes(cls: str) -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        shape = sample_vehicle(cls, rng)
        for value, (lo, hi) in zip(shape.size, _RANGES[cls], strict=True):
            assert lo - 1e-9 <= value <= hi + 1e-9
        lo, hi = shape.mesh.bounds
        assert np.allclose(lo, -shape.size / 2) and np.allclose(hi, shape.size / 2)
        placed = place_vehicle("v", shape, 3.0, -4.0, 0.7)
        grown = placed.box + np.r_[0, 0, 0, 1e-6, 1e-6, 1e-6, 0]  # vertices lie on the faces
        assert points_in_boxes(placed.mesh.vertices, grown[None]).all()
        assert placed.box[2] == pytest.approx(shape.size[2] / 2)  # standing on the ground


def test_car_is_not_a_box() -> None:
    shape = sample_vehicle("car", np.random.default_rng(1))
    length, width, height = shape.size
    top = shape.mesh.vertices[:, 2] > height / 2 - 1e-6
    roof = shape.mesh.vertices[top]
    # The roof is a narrower, shorter cabin, not the full footprint.
    assert np.ptp(roof[:, 0]) < 0.5 * length and np.ptp(roof[:, 1]) < width - 0.3
    assert len(shape.mesh.faces) > 50  # body, cabin and wheels


def test_connected_cars_stay_below_the_roof_lidar() -> None:
    rng = np.random.default_rng(2)
    assert all(sample_vehicle("car", rng, max_height=1.55).size[2] <= 1.55 for _ in range(50))


def test_world_maps_faces_to_objects() -> None:
    rng = np.random.default_rng(3)
    a = place_vehicle("a", sample_vehicle("car", rng), 0.0, 0.0, 0.0)
    b = place_vehicle("b", sample_vehicle("truck", rng), 10.0, 0.0, 0.0)
    world = World.assemble(0.0, [], [a, b])
    assert world.ids == ("a", "b") and world.classes == ("car", "truck")
    (layer,) = world.layers
    assert (layer.face_object == 0).sum() == len(a.mesh.faces)
    assert (layer.face_object == 1).sum() == len(b.mesh.faces)
    assert world.index("b") == 1 and world.boxes.shape == (2, 7)
