"""The tasks registered as ManiSkill3 environments: placed, segmented and scored like the keyframe
environment."""

import gymnasium as gym
import numpy as np
import pytest

import pocr_bench
from pocr_bench.sim.env import sample_episode
from pocr_bench.task.spec import task_names

from ..conftest import require_sapien


@pytest.fixture(scope="module")
def maniskill():
    require_sapien()
    import pocr_bench.sim.maniskill_envs as module  # noqa: PLC0415 - after the Vulkan driver check

    made = []

    def make(task, **kwargs):
        env = gym.make(
            module.env_id(task),
            obs_mode="rgb+segmentation",
            sim_backend="physx_cpu",
            render_backend="cpu",
            **kwargs,
        )
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()


def test_every_task_is_registered():
    # Late: maniskill_envs puts the Vulkan driver and asset folder in place when it is imported.
    from mani_skill.utils.registration import REGISTERED_ENVS  # noqa: PLC0415 - see above

    import pocr_bench.sim.maniskill_envs as module  # noqa: PLC0415 - see above

    assert module.env_id("pick_up_cup") == "pocr_bench/PickUpCup-v0"
    for task in task_names():
        assert module.env_id(task) in REGISTERED_ENVS


def test_maniskill_env_places_the_episode_like_the_keyframe_env(maniskill):
    env = maniskill("put_rubbish_in_bin")
    keyframe_env = pocr_bench.make_env("put_rubbish_in_bin", backend="sapien", image_size=32)
    try:
        for seed in (0, 7):
            env.reset(seed=seed)
            sample = sample_episode(keyframe_env.task, keyframe_env.models, np.random.default_rng(seed))
            for name, (x, y, _) in sample.placement.items():
                np.testing.assert_allclose(env.unwrapped.sim.get_object_pose(name)[0][:2], (x, y), atol=1e-6)
    finally:
        keyframe_env.close()


def test_maniskill_segmentation_maps_to_the_object_names(maniskill):
    env = maniskill("pick_up_cup")
    obs, _ = env.reset(seed=0)
    unwrapped = env.unwrapped
    assert set(unwrapped.object_ids.values()) == {"target_cup", "distractor_cup", "robot"}
    seg = unwrapped.object_segmentation(obs["sensor_data"]["front"]["segmentation"][0, ..., 0].cpu().numpy())
    keyframe_env = pocr_bench.make_env("pick_up_cup", backend="sapien", image_size=128)
    try:
        reference, info = keyframe_env.reset(seed=0)
        for object_id, name in info["objects"].items():
            ours, theirs = seg == object_id, reference["seg"] == object_id
            assert ours.sum() > 15, name
            assert (ours & theirs).sum() / (ours | theirs).sum() > 0.8, name
    finally:
        keyframe_env.close()


def test_maniskill_success_is_the_task_files_condition(maniskill):
    env = maniskill("close_box")
    env.reset(seed=0)
    unwrapped = env.unwrapped
    assert not bool(unwrapped.evaluate()["success"][0])
    unwrapped.sim.set_joint_state("box", [np.radians(2)], [0.0])  # moved 148° of the 149° it needs
    assert not bool(unwrapped.evaluate()["success"][0])
    unwrapped.sim.set_joint_state("box", [np.radians(0.5)], [0.0])
    assert bool(unwrapped.evaluate()["success"][0])
