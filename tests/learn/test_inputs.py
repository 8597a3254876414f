"""A policy's inputs: proprioception with the keyframes reached, the state's features."""

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pocr_bench.bench.methods import get_method
from pocr_bench.learn.inputs import keyframes_done, policy_inputs, randomised_headings, state_features
from pocr_bench.task.spec import load_task


def test_proprioception_counts_the_keyframes_reached():
    episodes = np.array([0, 0, 0, 1, 1])
    done = keyframes_done(episodes, np.array([False, True, True, False, True]))
    assert done.tolist() == [0, 1, 2, 0, 1]  # a rollout's step counter at the same states
    proprio = np.arange(40, dtype=np.float32).reshape(5, 8)
    inputs = policy_inputs(get_method("effnet"), {"features": np.zeros((5, 3))}, None, proprio, done)
    # By default the finger opening and the count, as ARM gives: the end-effector pose is left out.
    assert inputs["proprio"].tolist() == [[7, 0], [15, 1], [23, 2], [31, 0], [39, 1]]
    with_pose = policy_inputs(
        get_method("effnet"), {"features": np.zeros((5, 3))}, None, proprio, done, "pose+gripper"
    )
    assert with_pose["proprio"].shape == (5, 9) and with_pose["proprio"][:, :8].tolist() == proprio.tolist()


def test_state_features_are_positions_and_the_randomised_headings():
    yaw = np.array([0.3, -1.0])
    quats = Rotation.from_euler("z", yaw[:, None]).as_quat()
    poses = np.stack(
        [np.concatenate([[0.5, 0.1, 0.02], quats[0]]), np.concatenate([[0.4, -0.1, 0.0], quats[1]])]
    )[None]
    features = state_features(poses, (True, False))
    np.testing.assert_allclose(
        features[0], [0.5, 0.1, 0.02, np.cos(0.3), np.sin(0.3), 0.4, -0.1, 0.0], atol=1e-6
    )
    # The earlier pick_up_cup drew no headings; now the whole task turns, and every object with it.
    earlier = Path(__file__).parents[2] / "reports" / "earlier" / "study" / "tasks" / "pick_up_cup.toml"
    assert randomised_headings(load_task(str(earlier))) == (False, False)
    assert randomised_headings(load_task("pick_up_cup")) == (True, True)
    assert randomised_headings(load_task("close_box")) == (True,)
    assert get_method("state").weights() == [] and get_method("state").frozen_dim == 0
    assert get_method("pocr/gt-effnet").frozen_dim == 1280 and get_method("pocr/gt-none").frozen_dim == 0
