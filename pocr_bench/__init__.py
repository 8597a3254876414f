"""pocr-bench: pre-trained object-centric representations for robot manipulation, benchmarked."""

from __future__ import annotations

from .cpu import pin_cpu_kernels
from .sim.gym_ids import register_keyframe_envs

__version__ = "0.1.0"

pin_cpu_kernels()  # before any torch operation picks its kernels (pocr_bench/cpu.py)
register_keyframe_envs()  # gym.make("pocr_bench/PickUpCup-pybullet-v0") (pocr_bench/sim/gym_ids.py)


def make_env(task, backend: str = "pybullet", image_size: int = 128, **kwargs):
    """Build the keyframe environment for a task name, a task-file path or a loaded spec."""
    from .sim.env import KeyframeEnv

    return KeyframeEnv(task, backend=backend, image_size=image_size, **kwargs)


def expert_actions(env):
    """The scripted expert's keyframe actions for the environment's current episode."""
    from .demos.expert import expert_actions as _expert_actions

    return _expert_actions(env)


__all__ = ["make_env", "expert_actions", "__version__"]
