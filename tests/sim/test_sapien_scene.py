"""SAPIEN's scene helpers that need no renderer: quaternion order, the camera's orientation and
principal point, and the table from entity ids to object numbers."""

import numpy as np

from pocr_bench.sim.geometry import rotate
from pocr_bench.sim.sapien_scene import look_at, principal_point, segmentation_lookup, wxyz, xyzw


def test_quaternions_change_order_and_back():
    assert wxyz((0.1, 0.2, 0.3, 0.9)) == [0.9, 0.1, 0.2, 0.3]
    np.testing.assert_array_equal(xyzw(wxyz((0.1, 0.2, 0.3, 0.9))), [0.1, 0.2, 0.3, 0.9])


def test_the_camera_s_x_axis_points_at_the_target_with_z_up():
    eye, target = (1.0, 0.0, 0.78), (0.45, 0.0, 0.0)
    quat = look_at(eye, target, (0.0, 0.0, 1.0))
    forward = np.subtract(target, eye) / np.linalg.norm(np.subtract(target, eye))
    np.testing.assert_allclose(rotate(quat, (1.0, 0.0, 0.0)), forward, atol=1e-9)
    assert rotate(quat, (0.0, 0.0, 1.0))[2] > 0 and abs(rotate(quat, (0.0, 1.0, 0.0))[2]) < 1e-9
    assert principal_point(128) == (64.5, 63.5)


def test_entity_ids_map_to_object_numbers_and_anything_else_to_zero():
    table = segmentation_lookup({5: 1, 2: 2, 9: 3})
    ids = np.array([[0, 2, 5], [9, 7, 42]])
    assert table[np.clip(ids, 0, len(table) - 1)].tolist() == [[0, 2, 1], [3, 0, 0]]
    assert segmentation_lookup({}).tolist() == [0, 0]
