"""The success vocabulary, implemented once against the backend-neutral environment.

Each condition is a function ``(env, **args) -> bool``; a task succeeds when all of its
conditions hold. Conditions read only object poses, joint positions, finger contacts and water
drops, so every backend is judged by the same code.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Protocol


class RunningTask(Protocol):
    """What the conditions ask of a running task: the keyframe env and the ManiSkill3 envs both
    answer it (``pocr_bench.sim.env.TaskQueries``)."""

    task: Any  # the TaskSpec
    sim: Any  # the backend: finger contacts
    gripper_open: bool

    def object_position(self, name: str): ...
    def object_centre(self, name: str): ...
    def start_position(self, name: str): ...
    def in_region(self, point, region_ref: str, above: bool = False) -> bool: ...
    def joint_position(self, name: str, joint: str) -> float: ...
    def drops_in(self, region_ref: str) -> int: ...


def grasped(env: RunningTask, object: str) -> bool:
    return not env.gripper_open and all(env.sim.finger_contacts(object))


def nothing_grasped(env: RunningTask) -> bool:
    return not any(all(env.sim.finger_contacts(name)) for name in env.task.object_names)


def lifted(env: RunningTask, object: str, height: float) -> bool:
    return env.object_position(object)[2] - env.start_position(object)[2] >= height


def inside(env: RunningTask, object: str, region: str) -> bool:
    return env.in_region(env.object_centre(object), region)


def joint_at(env: RunningTask, object: str, joint: str, target_deg: float, tolerance_deg: float) -> bool:
    return abs(env.joint_position(object, joint) - math.radians(target_deg)) <= math.radians(tolerance_deg)


def joint_moved(env: RunningTask, object: str, joint: str, more_than_rad: float) -> bool:
    start = env.task.object(object).joints.get(joint, (0.0, 0.0))[0]
    return abs(env.joint_position(object, joint) - start) > more_than_rad


def poured(env: RunningTask, region: str, at_least: int) -> bool:
    return env.drops_in(region) >= at_least


CONDITION_FUNCTIONS: dict[str, Callable[..., bool]] = {
    "grasped": grasped,
    "nothing_grasped": nothing_grasped,
    "lifted": lifted,
    "inside": inside,
    "joint_at": joint_at,
    "joint_moved": joint_moved,
    "poured": poured,
}


def evaluate(env: RunningTask) -> dict[str, bool]:
    """Each condition's description and whether it holds now."""
    return {c.describe(): bool(CONDITION_FUNCTIONS[c.kind](env, **c.args)) for c in env.task.success}
