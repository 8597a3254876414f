"""pocr-bench: pre-trained object-centric representations for robot manipulation, benchmarked."""

from __future__ import annotations

import sys

from .cpu import pin_cpu_kernels

__version__ = "0.1.0"

pin_cpu_kernels()  # before any torch operation picks its kernels (pocr_bench/cpu.py)
if "gymnasium" in sys.modules:
    # gym.make("pocr_bench/PickUpCup-pybullet-v0") after `import gymnasium, pocr_bench`, at no cost
    # then; otherwise `import pocr_bench.sim.gym_ids` registers them (pocr_bench/sim/gym_ids.py).
    # gymnasium is not imported here: it would triple every command's start-up (0.12 -> 0.35 s).
    from .sim import gym_ids  # noqa: F401


def make_env(task, backend: str = "pybullet", image_size: int = 128, **kwargs):
    """Build the keyframe environment for a task name, a task-file path or a loaded spec."""
    from .sim.env import KeyframeEnv  # noqa: PLC0415 (start-up: `import pocr_bench` stays light)

    return KeyframeEnv(task, backend=backend, image_size=image_size, **kwargs)


def expert_actions(env):
    """The scripted expert's keyframe actions for the environment's current episode."""
    from .demos.expert import expert_actions as _expert_actions  # noqa: PLC0415 (start-up: as in make_env)

    return _expert_actions(env)


__all__ = ["make_env", "expert_actions", "__version__"]
