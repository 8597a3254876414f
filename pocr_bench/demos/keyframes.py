"""Keyframe discovery on a dense trajectory, by the heuristic of ARM / C2F-ARM / PerAct.

Frame i is a keyframe when the gripper's open state changed at i, when i is the last frame, or
when the arm has stopped: every joint velocity within ``velocity_tolerance`` of zero, the
gripper state unchanged over frames i-2..i+1, i not the second-to-last frame, and at least
``stop_buffer`` frames since the previous stop. If the last two keyframes are adjacent, the
earlier one is dropped.
"""

from __future__ import annotations

import numpy as np


def discover_keyframes(
    joint_velocities: np.ndarray,
    gripper_open: np.ndarray,
    velocity_tolerance: float = 0.1,
    stop_buffer: int = 4,
) -> list[int]:
    velocities = np.asarray(joint_velocities)
    gripper = np.asarray(gripper_open).astype(bool)
    count = len(gripper)
    keyframes: list[int] = []
    buffer = 0
    previous_gripper = gripper[0] if count else True
    for i in range(count):
        gripper_steady = (
            2 <= i < count - 2 and gripper[i] == gripper[i + 1] == gripper[i - 1] == gripper[i - 2]
        )
        stopped = (
            buffer <= 0
            and gripper_steady
            and i != count - 2
            and bool(np.all(np.abs(velocities[i]) <= velocity_tolerance))
        )
        buffer = stop_buffer if stopped else buffer - 1
        if i != 0 and (gripper[i] != previous_gripper or i == count - 1 or stopped):
            keyframes.append(i)
        previous_gripper = gripper[i]
    if len(keyframes) > 1 and keyframes[-1] - 1 == keyframes[-2]:
        keyframes.pop(-2)
    return keyframes


def next_keyframe_targets(frames: np.ndarray, keyframes: list[int]) -> np.ndarray:
    """For each frame index, the first keyframe strictly after it (-1 if none)."""
    keys = np.asarray(keyframes)
    positions = np.searchsorted(keys, np.asarray(frames), side="right")
    return np.where(positions < len(keys), keys[np.minimum(positions, len(keys) - 1)], -1)
