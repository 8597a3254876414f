"""The success vocabulary, implemented once against the backend-neutral environment.

Each condition is a function ``(env, **args) -> bool``; a task succeeds when all of its
conditions hold. Conditions read only object poses, joint positions, finger contacts and water
drops, so every backend is judged by the same code.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from ..sim.env import KeyframeEnv


def grasped(env: KeyframeEnv, object: str) -> bool:
    return not env.gripper_open and all(env.sim.finger_contacts(object))


def nothing_grasped(env: KeyframeEnv) -> bool:
    return not any(all(env.sim.finger_contacts(name)) for name in env.task.object_names)


def lifted(env: KeyframeEnv, object: str, height: float) -> bool:
    return env.object_position(object)[2] - env.start_position(object)[2] >= height


def inside(env: KeyframeEnv, object: str, region: str) -> bool:
    return env.in_region(env.object_centre(object), region)


def joint_at(env: KeyframeEnv, object: str, joint: str, target_deg: float, tolerance_deg: float) -> bool:
    return abs(env.joint_position(object, joint) - math.radians(target_deg)) <= math.radians(tolerance_deg)


def poured(env: KeyframeEnv, region: str, at_least: int) -> bool:
    return env.drops_in(region) >= at_least


CONDITION_FUNCTIONS: dict[str, Callable[..., bool]] = {
    "grasped": grasped,
    "nothing_grasped": nothing_grasped,
    "lifted": lifted,
    "inside": inside,
    "joint_at": joint_at,
    "poured": poured,
}


def evaluate(env: KeyframeEnv) -> dict[str, bool]:
    """Each condition's description and whether it holds now."""
    return {c.describe(): bool(CONDITION_FUNCTIONS[c.kind](env, **c.args)) for c in env.task.success}
