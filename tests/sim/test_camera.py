"""The front camera every backend renders from."""

import dataclasses

import numpy as np
import pytest

from pocr_bench.sim.base import TABLE_CENTRE
from pocr_bench.sim.camera import Camera


def test_the_camera_looks_down_at_the_table_from_in_front_of_the_arm():
    camera = Camera()
    view = np.subtract(camera.target, camera.eye)
    assert view[2] < 0 and view[0] < 0  # down, and back towards the robot's base
    assert np.linalg.norm(np.subtract(camera.target[:2], TABLE_CENTRE[:2])) < 0.1
    assert 0 < camera.near < np.linalg.norm(view) < camera.far


def test_a_camera_is_a_value_shared_by_the_backends():
    camera = Camera(image_size=64)
    assert camera == Camera(64) and camera != Camera() and hash(camera) == hash(Camera(64))
    with pytest.raises(dataclasses.FrozenInstanceError):
        camera.image_size = 32
