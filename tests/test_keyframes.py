import numpy as np
import pytest

from pocr_bench.demos.dataset import episode_arrays, run_expert_episode
from pocr_bench.demos.keyframes import discover_keyframes, next_keyframe_targets

from .conftest import TASKS


def test_heuristic_on_a_synthetic_trajectory():
    # moving 0-4, stopped 5-12, moving 13-17, gripper closes at 18, moving 19-24, end 25.
    velocity = np.ones((26, 7))
    velocity[5:13] = 0.0
    velocity[18:20] = 0.0
    gripper = np.ones(26)
    gripper[18:] = 0
    keyframes = discover_keyframes(velocity, gripper)
    assert keyframes[0] == 5  # first stopped frame
    assert 10 in keyframes  # still stopped once the 4-frame buffer has run out
    assert 18 in keyframes  # gripper change
    assert keyframes[-1] == 25  # last frame
    assert 6 not in keyframes and 7 not in keyframes


def test_adjacent_final_keyframes_are_merged():
    velocity = np.ones((12, 7))
    velocity[9:] = 0.0
    assert discover_keyframes(velocity, np.ones(12)) == [9, 11]  # a stop, then the last frame
    gripper = np.ones(12)
    gripper[10:] = 0  # a gripper change on the second-to-last frame
    assert discover_keyframes(np.ones((12, 7)), gripper) == [11]  # 10 and 11 are adjacent: 10 goes


def test_next_keyframe_targets():
    np.testing.assert_array_equal(next_keyframe_targets(np.array([0, 5, 6, 9]), [5, 9]), [5, 9, 9, -1])


# Tolerance: every commanded keyframe has a discovered keyframe within this many frames, and
# the heuristic adds at most 1.5 extra keyframes per commanded one (it also stops while the
# gripper closes, and a gripper change is a keyframe of its own).
FRAME_TOLERANCE = 3


@pytest.mark.parametrize("task", TASKS)
def test_discovery_recovers_the_commanded_keyframes(env_factory, task):
    env = env_factory(task)
    episode = run_expert_episode(env, seed=0)
    assert episode.success
    gripper = episode.dense_states[:, env.state_slice("scalars")][:, 1]
    qd = episode.dense_states[:, env.state_slice("robot_qd")][:, :7]
    found = discover_keyframes(qd, gripper)
    for change in episode.gripper_changes:
        assert change in found, f"gripper change at frame {change} missed: {found}"
    for commanded in episode.commanded_keyframes:
        assert min(abs(k - commanded) for k in found) <= FRAME_TOLERANCE, (commanded, found)
    assert len(found) <= 2.5 * len(episode.commanded_keyframes)


@pytest.mark.parametrize("task", ["pick_up_cup", "close_box", "phone_on_base"])
def test_replaying_discovered_keyframes_succeeds(env_factory, task):
    env = env_factory(task)
    for seed in (0, 1):
        episode = run_expert_episode(env, seed=seed)
        arrays = episode_arrays(env, episode)
        actions = arrays["actions"][arrays["is_keyframe"] | (arrays["frame_index"] == 0)]
        env.reset(seed=seed)
        for action in actions:
            *_, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        assert info["success"], (task, seed, info["conditions"])
