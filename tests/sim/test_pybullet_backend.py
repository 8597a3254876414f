"""The PyBullet backend itself: its own client, a frame at any size, the robot's segmentation id
(the environment contract runs on it in test_env.py)."""

import numpy as np

import pocr_bench
from pocr_bench.sim.pybullet_backend import PyBulletBackend


def test_a_frame_at_the_camera_s_size_or_another_and_the_robot_in_the_segmentation():
    env = pocr_bench.make_env("close_box", backend="pybullet", image_size=32)
    other = pocr_bench.make_env("close_box", backend="pybullet", image_size=32)
    try:
        assert isinstance(env.backend, PyBulletBackend) and env.backend.client != other.backend.client
        env.reset(seed=0)
        rgb, seg = env.backend.render()
        assert rgb.shape == (32, 32, 3) and rgb.dtype == np.uint8 and seg.shape == (32, 32)
        assert env.backend.render(16)[0].shape == (16, 16, 3)
        assert env.backend.robot_id == len(env.task.object_names) + 1
        assert {int(i) for i in np.unique(seg)} <= {0, env.backend.robot_id, *range(1, env.backend.robot_id)}
        assert (seg == env.backend.robot_id).any()
    finally:
        env.close()
        other.close()
