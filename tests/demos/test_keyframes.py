import numpy as np
import pytest

from pocr_bench.demos.dataset import episode_arrays, run_expert_episode
from pocr_bench.demos.keyframes import (
    VISIT_DISTANCE_M,
    arm_keyframes,
    discover_keyframes,
    next_keyframe_targets,
    one_per_visit,
)

from ..conftest import TASKS


def test_heuristic_on_a_synthetic_trajectory():
    # moving 0-4, stopped 5-12, moving 13-17, gripper closes at 18, moving 19-24, end 25.
    velocity = np.ones((26, 7))
    velocity[5:13] = 0.0
    velocity[18:20] = 0.0
    gripper = np.ones(26)
    gripper[18:] = 0
    keyframes = arm_keyframes(velocity, gripper)
    assert keyframes[0] == 5  # first stopped frame
    assert 10 in keyframes  # still stopped once the 4-frame buffer has run out
    assert 18 in keyframes  # gripper change
    assert keyframes[-1] == 25  # last frame
    assert 6 not in keyframes and 7 not in keyframes


def test_adjacent_final_keyframes_are_merged():
    velocity = np.ones((12, 7))
    velocity[9:] = 0.0
    assert arm_keyframes(velocity, np.ones(12)) == [9, 11]  # a stop, then the last frame
    gripper = np.ones(12)
    gripper[10:] = 0  # a gripper change on the second-to-last frame
    assert arm_keyframes(np.ones((12, 7)), gripper) == [11]  # 10 and 11 are adjacent: 10 goes


def test_next_keyframe_targets():
    np.testing.assert_array_equal(next_keyframe_targets(np.array([0, 5, 6, 9]), [5, 9]), [5, 9, 9, -1])


def _poses(points) -> np.ndarray:
    """(T, 7) end-effector poses at the given xyz, all with one orientation."""
    return np.array([[*p, 0.0, 0.0, 0.0, 1.0] for p in points], dtype=np.float64)


def test_one_keyframe_per_gripper_state_of_a_visit():
    # 0 start, 1-3 travel to A, stop at A (4), close there (5), settle (6); travel, stop at B (8)
    # twice (9); open there (10), end (11).
    a, b = (0.4, 0.0, 0.02), (0.6, 0.2, 0.2)
    points = [
        (0.4, 0.0, 0.3),
        (0.4, 0, 0.2),
        (0.4, 0, 0.1),
        (0.4, 0, 0.05),
        a,
        a,
        a,
        (0.5, 0.1, 0.1),
        b,
        b,
        b,
        b,
    ]
    gripper = np.array([1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 1, 1], dtype=bool)
    kept = one_per_visit([4, 5, 6, 8, 9, 10, 11], gripper, _poses(points))
    assert kept == [6, 11]  # A closed, B open: the arrivals and the repeats go
    # A small settling drift is still the same visit; a real move is not.
    drifted = [(0.4, 0.0, 0.3), a, (a[0] + 0.8 * VISIT_DISTANCE_M, a[1], a[2]), (0.4, 0.0, 0.3)]
    assert one_per_visit([1, 2, 3], np.ones(4, dtype=bool), _poses(drifted)) == [2, 3]


def test_a_visit_keeps_each_gripper_change_and_the_start_pose_none():
    here = (0.4, 0.0, 0.02)
    # Close, then open again, at one pose: both changes stay (only the open arrival goes).
    gripper = np.array([1, 1, 1, 0, 1], dtype=bool)
    assert one_per_visit([2, 3, 4], gripper, _poses([(0.4, 0, 0.3), here, here, here, here])) == [3, 4]
    # A stop where the arm started commands nothing; a gripper change there does.
    start = (0.4, 0.0, 0.3)
    assert one_per_visit([1, 3], np.ones(4, dtype=bool), _poses([start, start, here, here])) == [3]
    gripper = np.array([1, 0, 0, 0], dtype=bool)
    assert one_per_visit([1, 3], gripper, _poses([start, start, here, here])) == [1, 3]


# Where the expert's keyframes are, for every task: as many discovered keyframes as the expert
# commanded, each within a centimetre of the commanded pose (the heuristic alone found 1 to 2.5
# times as many, their number varying from demo to demo).
@pytest.mark.parametrize("task", TASKS)
def test_discovery_recovers_the_commanded_keyframes(env_factory, task):
    env = env_factory(task)
    episode = run_expert_episode(env, seed=0)
    assert episode.success
    gripper = episode.dense_states[:, env.state_slice("scalars")][:, 1]
    qd = episode.dense_states[:, env.state_slice("robot_qd")][:, :7]
    found = discover_keyframes(qd, gripper, episode.ee_poses)
    commanded = episode.commanded_keyframes
    assert len(found) == len(commanded), (found, commanded)
    gaps = np.linalg.norm(episode.ee_poses[found, :3] - episode.ee_poses[commanded, :3], axis=1)
    assert gaps.max() <= VISIT_DISTANCE_M, (found, commanded, gaps)
    for change in episode.gripper_changes:  # each change is kept, or a later frame of its visit is
        assert any(
            change <= k
            and np.linalg.norm(episode.ee_poses[k, :3] - episode.ee_poses[change, :3]) <= VISIT_DISTANCE_M
            for k in found
        ), (change, found)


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
