"""Keyframe discovery on a dense trajectory: the heuristic of ARM / C2F-ARM / PerAct, then one
keyframe per visit of a pose.

The heuristic: frame i is a keyframe when the gripper's open state changed at i, when i is the
last frame, or when the arm has stopped: every joint velocity within ``velocity_tolerance`` of
zero, the gripper state unchanged over frames i-2..i+1, i not the second-to-last frame, and at
least ``stop_buffer`` frames since the previous stop. If the last two keyframes are adjacent, the
earlier one is dropped.

Then consecutive keyframes at one pose (the end effector within ``VISIT_DISTANCE_M`` and
``VISIT_ANGLE_DEG``) are one visit, and a visit keeps one keyframe per gripper change it makes:
the last frame while the gripper is in each new state. A visit that changes nothing keeps its
last frame. Why: the heuristic finds a visit as one, two or three keyframes, and which depends
on a race of a frame or two (whether the arm counts as stopped before the gripper starts to
move, whether it settles once or twice), so the same keyframe count meant different next
targets in different demos. On ``put_rubbish_in_bin``, 100 expert demos had 8, 9 or 10 keyframes
for the expert's 4 waypoints, and the ``state`` ceiling's held-out error after five keyframes
was 13-16 cm. Executing a keyframe moves to its pose first and then sets the gripper, so the
dropped keyframes command nothing the kept one does not. On every task's expert demos the
frames of one visit lie within 0.5 cm and 0.03 deg, distinct keyframes at least 3 cm apart.
This is a deviation from the heuristic the paper uses; ``KEYFRAME_RULE`` names it in every demo
file and in every run's configuration hash.
"""

from __future__ import annotations

import numpy as np

from ..errors import UsageError
from ..sim.geometry import angle_between
from ..task.spec import task_digest

VISIT_DISTANCE_M = 0.01
VISIT_ANGLE_DEG = 2.0
KEYFRAME_RULE = f"arm-heuristic/one-per-visit-{VISIT_DISTANCE_M}m-{VISIT_ANGLE_DEG}deg"


def discover_keyframes(
    joint_velocities: np.ndarray,
    gripper_open: np.ndarray,
    ee_poses: np.ndarray,
    velocity_tolerance: float = 0.1,
    stop_buffer: int = 4,
) -> list[int]:
    """Keyframe indices of a dense trajectory: (T, 7) joint velocities, (T,) gripper open flags
    and (T, 7) end-effector poses (xyz, quaternion xyzw)."""
    return one_per_visit(
        arm_keyframes(joint_velocities, gripper_open, velocity_tolerance, stop_buffer),
        np.asarray(gripper_open).astype(bool),
        np.asarray(ee_poses, dtype=np.float64),
    )


def arm_keyframes(
    joint_velocities, gripper_open, velocity_tolerance: float = 0.1, stop_buffer: int = 4
) -> list[int]:
    """The heuristic alone (the module's first paragraph)."""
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


def one_per_visit(keyframes: list[int], gripper: np.ndarray, ee_poses: np.ndarray) -> list[int]:
    """``keyframes`` with each visit of a pose reduced to the last frame of each gripper state it
    holds there (see the module's docstring); frame 0 opens the first visit, unkept."""

    def same_pose(a: int, b: int) -> bool:
        return bool(
            np.linalg.norm(ee_poses[a, :3] - ee_poses[b, :3]) <= VISIT_DISTANCE_M
            and np.degrees(angle_between(ee_poses[a, 3:7], ee_poses[b, 3:7])) <= VISIT_ANGLE_DEG
        )

    visits: list[list[int]] = []
    for frame in [0, *keyframes]:
        if visits and same_pose(visits[-1][-1], frame):
            visits[-1].append(frame)
        else:
            visits.append([frame])
    kept: list[int] = []
    state_before = gripper[0]
    for visit in visits:
        # The last frame of each run of one gripper state within the visit.
        ends = [
            f for f, after in zip(visit, [*visit[1:], None]) if after is None or gripper[after] != gripper[f]
        ]
        if visit[0] == 0:
            ends = ends[1:]  # the start pose: nothing moved there
        elif len(ends) > 1 and gripper[ends[0]] == state_before:
            ends = ends[1:]  # the arrival: the next keyframe moves here before it sets the gripper
        kept += ends
        state_before = gripper[visit[-1]]
    return kept or keyframes[-1:]


def check_keyframe_rule(attrs: dict, path) -> None:
    """A demo file's keyframes must be found by this code's rule: one line naming both, else."""
    if attrs.get("keyframe_rule") != KEYFRAME_RULE:
        raise UsageError(
            f"{path} holds keyframes found by the rule {attrs.get('keyframe_rule')!r}, but this code "
            f"trains on {KEYFRAME_RULE!r}: delete the file and collect the demos again"
        )


def check_task_digest(attrs: dict, path, task) -> None:
    """A demo file must have been collected from the task as its file defines it now."""
    found, now = attrs.get("task_digest"), task_digest(task)
    if found != now:
        raise UsageError(
            f"{path} was collected from {'another version of' if found else 'an unrecorded version of'} "
            f"task {attrs.get('task')!r} (task digest {found!r}, the task file now gives "
            f"{now!r}): delete the file and collect the demos again"
        )


def next_keyframe_targets(frames: np.ndarray, keyframes: list[int]) -> np.ndarray:
    """For each frame index, the first keyframe strictly after it (-1 if none)."""
    keys = np.asarray(keyframes)
    positions = np.searchsorted(keys, np.asarray(frames), side="right")
    return np.where(positions < len(keys), keys[np.minimum(positions, len(keys) - 1)], -1)
