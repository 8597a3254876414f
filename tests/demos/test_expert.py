"""The scripted expert: the task file's waypoints resolved against the poses of the moment, and
its rollout recording the poses it reached."""

from types import SimpleNamespace

import numpy as np

from pocr_bench.demos.expert import expert_actions, expert_rollout, resolve_waypoint
from pocr_bench.sim.geometry import quat_from_rpy
from pocr_bench.task.spec import Waypoint

IDENTITY = (0.0, 0.0, 0.0, 1.0)


class _Env:
    """Objects at fixed poses; each step reports the commanded pose 1 mm lower as reached."""

    def __init__(self, waypoints, succeeds_after=2):
        self.task = SimpleNamespace(expert=waypoints)
        self.poses = {"world": ((0.0, 0.0, 0.0), IDENTITY), "cup": ((0.5, 0.1, 0.0), IDENTITY)}
        self.succeeds_after, self.seeds = succeeds_after, []

    def frame_pose(self, name):
        return self.poses[name]

    def reset(self, seed):
        self.seeds.append(seed)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        proprio = np.r_[action[:3] - (0, 0, 0.001), action[3:7], 0.04]
        done = self.steps >= self.succeeds_after
        return {"proprio": proprio}, float(done), done, False, {"success": done}


def _waypoint(name, frame, xyz, gripper_open, rpy=(180.0, 0.0, 0.0)):
    return Waypoint(name, frame, xyz, rpy, gripper_open, rotation_frame="world")


WAYPOINTS = [
    _waypoint("above", "cup", (0.0, 0.0, 0.1), True),
    _waypoint("grasp", "cup", (0.0, 0.0, 0.02), False),
    _waypoint("lift", "world", (0.5, 0.1, 0.3), False),
]


def test_a_waypoint_is_its_frame_s_position_plus_its_offset_and_the_gripper_command():
    env = _Env(WAYPOINTS)
    action = resolve_waypoint(env, WAYPOINTS[0])
    assert action.dtype == np.float32 and action.shape == (8,)
    np.testing.assert_allclose(action[:3], (0.5, 0.1, 0.1), atol=1e-6)
    assert abs(abs(np.dot(action[3:7], quat_from_rpy(np.radians((180.0, 0.0, 0.0))))) - 1) < 1e-6
    assert [a[7] for a in expert_actions(env)] == [1.0, 0.0, 0.0]
    env.poses["cup"] = ((0.4, -0.1, 0.0), IDENTITY)  # planned from the poses at this moment
    np.testing.assert_allclose(expert_actions(env)[1][:3], (0.4, -0.1, 0.02), atol=1e-6)


def test_the_rollout_keeps_the_reached_poses_until_the_episode_ends():
    env = _Env(WAYPOINTS, succeeds_after=2)
    reached, success = expert_rollout(env, seed=7)
    assert env.seeds == [7] and success and len(reached) == 2  # the third keyframe is never asked
    np.testing.assert_allclose(reached[0][:3], (0.5, 0.1, 0.099), atol=1e-6)
    assert reached[0][7] == 1.0 and reached[1][7] == 0.0 and reached[0].dtype == np.float32
    assert expert_rollout(_Env(WAYPOINTS, succeeds_after=9), 0)[1] is False
