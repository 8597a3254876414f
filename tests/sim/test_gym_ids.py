"""The PyBullet keyframe environments under gymnasium's ids: gym.make and check_env on every task."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pocr_bench
from pocr_bench.errors import UsageError
from pocr_bench.sim.gym_ids import keyframe_env_id
from pocr_bench.task.spec import tasks_dir

TASKS = sorted(p.stem for p in tasks_dir().glob("*.toml"))


def test_the_ids_are_there_after_import_gymnasium_and_pocr_bench_but_the_command_line_stays_light():
    registered = (
        "import gymnasium, pocr_bench; print('pocr_bench/CloseBox-pybullet-v0' in gymnasium.registry)"
    )
    light = "import sys, pocr_bench.cli; print('gymnasium' in sys.modules)"
    outputs = [
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout.strip()
        for code in (registered, light)
    ]
    assert outputs == ["True", "False"]


def test_every_task_file_has_an_id():
    assert [keyframe_env_id(t) for t in TASKS] == pocr_bench.sim.gym_ids.register_keyframe_envs()
    assert keyframe_env_id("pick_up_cup") == "pocr_bench/PickUpCup-pybullet-v0"
    assert all(keyframe_env_id(t) in gym.registry for t in TASKS)


@pytest.mark.parametrize("task", TASKS)
def test_gym_make_builds_the_keyframe_env_and_check_env_passes(task):
    env = gym.make(keyframe_env_id(task), image_size=48)
    try:
        inner = env.unwrapped
        assert inner.task.name == task and inner.backend_name == "pybullet"
        assert inner.camera.image_size == 48
        # gymnasium's own checker: spaces, seeding determinism, render modes (through the spec).
        check_env(inner, skip_render_check=False)
    finally:
        env.close()


def test_gym_make_gives_the_episode_of_make_env():
    made, direct = (
        gym.make(keyframe_env_id("close_box"), image_size=48),
        pocr_bench.make_env("close_box", image_size=48),
    )
    try:
        observed, _ = made.reset(seed=5)
        expected, _ = direct.reset(seed=5)
        assert observed.keys() == expected.keys()
        for key in expected:
            np.testing.assert_array_equal(observed[key], expected[key])
    finally:
        made.close()
        direct.close()


def test_an_unknown_render_mode_is_one_line():
    with pytest.raises(UsageError, match="render mode 'ansi'.*'rgb_array'"):
        pocr_bench.make_env("close_box", render_mode="ansi")
