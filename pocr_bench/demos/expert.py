"""The scripted expert: the task file's waypoints, resolved against privileged object poses."""

from __future__ import annotations

import numpy as np

from ..sim.reach import waypoint_pose


def resolve_waypoint(env, waypoint) -> np.ndarray:
    """One waypoint as an 8-vector action, resolved against the env's poses at this moment."""
    pos, quat = waypoint_pose(env.frame_pose, waypoint)
    return np.concatenate([pos, quat, [1.0 if waypoint.gripper_open else 0.0]]).astype(np.float32)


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
