"""The scripted expert: the task file's waypoints, resolved against privileged object poses."""

from __future__ import annotations

import math

import numpy as np

from ..sim.geometry import angle_between, canonical, compose, quat_from_rpy

# The Panda hand is symmetric under a half turn about its approach axis.
HALF_TURN = quat_from_rpy((0.0, 0.0, math.pi))
HOME_QUAT = quat_from_rpy((math.pi, 0.0, 0.0))


def resolve_waypoint(env, waypoint) -> np.ndarray:
    """One waypoint as an 8-vector action: its frame's position and ``rotation_frame``'s axes."""
    frame_pos, _ = env.frame_pose(waypoint.frame)
    _, frame_quat = env.frame_pose(waypoint.rotation_frame)
    pos, quat = compose(frame_pos, frame_quat, waypoint.xyz, quat_from_rpy(np.radians(waypoint.rpy_deg)))
    if waypoint.yaw_symmetric:
        flipped = compose(pos, quat, (0, 0, 0), HALF_TURN)[1]
        if angle_between(flipped, HOME_QUAT) < angle_between(quat, HOME_QUAT):
            quat = flipped
    return np.concatenate([pos, canonical(quat), [1.0 if waypoint.gripper_open else 0.0]]).astype(np.float32)


def expert_actions(env) -> list[np.ndarray]:
    """The expert's keyframe actions for the current episode, planned from the poses at this moment."""
    return [resolve_waypoint(env, waypoint) for waypoint in env.task.expert]


def expert_rollout(env, seed: int) -> tuple[list[np.ndarray], bool]:
    """The expert's episode on ``seed`` through ``env.step``: the keyframe poses it reached (xyz,
    quaternion from the proprioception, the commanded gripper) and whether it succeeded. What the
    demos teach is the reached pose, which differs from the commanded one where a target is out
    of reach."""
    env.reset(seed=seed)
    reached, info = [], {"success": False}
    for action in expert_actions(env):
        obs, _, terminated, truncated, info = env.step(action)
        reached.append(np.concatenate([obs["proprio"][:7], action[7:8]]).astype(np.float32))
        if terminated or truncated:
            break
    return reached, bool(info["success"])
