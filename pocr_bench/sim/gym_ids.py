"""gymnasium ids for the keyframe environment: ``gym.make("pocr_bench/PickUpCup-pybullet-v0")``.

Importing this module registers one id per task file of the package's ``tasks/`` folder
(``pick_up_cup`` becomes ``pocr_bench/PickUpCup-pybullet-v0``); so does ``import pocr_bench``
where gymnasium is imported already, and building a keyframe environment. ``gym.make``'s keyword arguments
go to :class:`~pocr_bench.sim.env.KeyframeEnv` as they do through ``pocr_bench.make_env``
(``image_size``, ``camera``); the environment ends its own episodes at the task's keyframe
limit, so no ``TimeLimit`` is added. The ManiSkill3 environments of the same task files have
their own ids (``pocr_bench/PickUpCup-v0``, :mod:`pocr_bench.sim.maniskill_envs`).
"""

from __future__ import annotations

from pathlib import Path

from gymnasium.envs.registration import register, registry

NAMESPACE = "pocr_bench"
KEYFRAME_ENTRY_POINT = "pocr_bench.sim.env:KeyframeEnv"
# The package's own task files; a plugin's or POCR_TASKS_DIR's tasks are built by name with
# make_env (their set is known only once the plugins are loaded, too late and too costly here).
PACKAGE_TASKS = Path(__file__).resolve().parents[2] / "tasks"


def camel_name(task: str) -> str:
    """``pick_up_cup`` -> ``PickUpCup``: the task's part of every gymnasium id."""
    return "".join(part.capitalize() for part in task.split("_"))


def keyframe_env_id(task: str) -> str:
    return f"{NAMESPACE}/{camel_name(task)}-pybullet-v0"


def register_keyframe_envs() -> list[str]:
    """Register the PyBullet keyframe environment of every task file of ``tasks/`` (again
    harmlessly: an id already registered is kept); returns the ids."""
    ids = []
    for path in sorted(PACKAGE_TASKS.glob("*.toml")):
        env_id = keyframe_env_id(path.stem)
        if env_id not in registry:
            register(
                env_id,
                entry_point=KEYFRAME_ENTRY_POINT,
                kwargs={"task": path.stem, "backend": "pybullet"},
            )
        ids.append(env_id)
    return ids


register_keyframe_envs()
