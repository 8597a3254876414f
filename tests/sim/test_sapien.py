"""What is particular to SAPIEN: the driver set-up, the ManiSkill3 registration and parity.

The environment contract itself runs on SAPIEN in test_env.py and test_keyframes.py.
"""

import json
import os
import subprocess

import numpy as np
import pytest

import pocr_bench
from pocr_bench.errors import UsageError
from pocr_bench.sim import vulkan
from pocr_bench.sim.env import sample_episode

from ..conftest import require_sapien
from ..runs import cli_command


def test_backports_source_is_derived_from_the_machines_own_entries(tmp_path):
    (tmp_path / "sources.list.d").mkdir()
    (tmp_path / "sources.list.d" / "debian.sources").write_text(
        "Types: deb\n# a comment\nURIs: file:///srv/mirror/debian\nSuites: bookworm bookworm-updates\n"
        "Components: main\n"
        "Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg\n\n"
        "Types: deb\nURIs: file:///srv/mirror/debian-security\nSuites: bookworm-security\nComponents: main\n"
    )
    text = vulkan.private_sources("bookworm", tmp_path)
    assert "URIs: file:///srv/mirror/debian\n" in text
    assert "Suites: bookworm bookworm-backports\n" in text
    assert "Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg" in text
    assert "debian-security" not in text


def test_backports_source_from_a_one_line_sources_list(tmp_path):
    (tmp_path / "sources.list.d").mkdir()
    (tmp_path / "sources.list").write_text(
        "deb [arch=amd64 signed-by=/k.gpg] file:///srv/mirror/debian bookworm main\n"
    )
    text = vulkan.private_sources("bookworm", tmp_path)
    assert "URIs: file:///srv/mirror/debian\n" in text and "Signed-By: /k.gpg" in text


def test_no_debian_source_is_a_usage_error(tmp_path):
    (tmp_path / "sources.list.d").mkdir()
    with pytest.raises(UsageError, match="no Debian 'bookworm' entry"):
        vulkan.private_sources("bookworm", tmp_path)


def test_without_a_vulkan_driver_sapien_fails_with_one_line(tmp_path):
    icd = tmp_path / "missing_icd.json"
    icd.write_text(
        json.dumps(
            {
                "file_format_version": "1.0.0",
                "ICD": {"library_path": str(tmp_path / "none.so"), "api_version": "1.3.0"},
            }
        )
    )
    env = dict(os.environ, VK_ICD_FILENAMES=str(icd))
    done = subprocess.run(
        cli_command(
            "collect",
            "--task",
            "close_box",
            "--num-demos",
            "1",
            "--backend",
            "sapien",
            "--out",
            str(tmp_path / "demos"),
            "--no-progress",
        ),
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.startswith("pocr-bench:")]
    assert len(lines) == 1 and "no usable Vulkan driver" in lines[0] and "pocr-bench setup" in lines[0]
    assert not (tmp_path / "demos" / "close_box.h5").exists()


def test_maniskill_asset_folder_is_the_project_cache():
    vulkan.activate()
    assert os.environ["MS_ASSET_DIR"].startswith(str(vulkan.cache_dir()))


def test_a_scene_per_episode_reuses_the_robot_parsed_once(monkeypatch):
    """Each episode gets a fresh PhysX scene (determinism), but the Panda's URDF is parsed and
    the objects' inertias fitted once per backend: they were two thirds of a scene's build."""
    require_sapien()
    from sapien.wrapper.urdf_loader import URDFLoader

    from pocr_bench.assets import urdf

    parses, fits = [], []
    parse = URDFLoader.load_file_as_articulation_builder
    fit = urdf.link_inertia
    monkeypatch.setattr(
        URDFLoader, "load_file_as_articulation_builder", lambda *a, **k: parses.append(1) or parse(*a, **k)
    )
    monkeypatch.setattr(
        "pocr_bench.sim.sapien_backend.link_inertia", lambda link: fits.append(1) or fit(link)
    )
    env = pocr_bench.make_env("close_box", backend="sapien", image_size=32)
    scenes = []
    for seed in range(3):
        env.reset(seed=seed)
        env.backend.step_physics()
        scenes.append(env.backend.scene)
    links = sum(len(model.links) for model in env.models.values())
    env.close()
    assert len({id(scene) for scene in scenes}) == 3  # rebuilt for every episode
    assert len(parses) == 1 and len(fits) == links


# ---------------------------------------------------------------------------------------------
# ManiSkill3 registration


@pytest.fixture(scope="module")
def maniskill():
    require_sapien()
    import gymnasium as gym

    import pocr_bench.sim.maniskill_envs as module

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
    from mani_skill.utils.registration import REGISTERED_ENVS

    import pocr_bench.sim.maniskill_envs as module  # first: it puts the driver and asset folder in place
    from pocr_bench.task.spec import task_names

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


# ---------------------------------------------------------------------------------------------
# Parity


def test_parity_report_compares_both_backends(tmp_path):
    require_sapien()
    from pocr_bench.bench.parity import task_parity, write_reports

    report = task_parity("pick_up_cup", episodes=2, image_size=64)
    assert report["episodes"] == 2 and len(report["per_episode"]) == 2
    for backend in ("pybullet", "sapien"):
        assert report[backend]["successes"] == 2
        assert report[backend]["mean_keyframes"] >= 3
    # Same seed, same placement on both simulators: the cups start within a few millimetres.
    assert report["mean_start_position_difference_m"] < 0.005
    assert report["mask_frames"] == 8
    for name, iou in report["mask_iou"].items():
        assert 0.6 < iou <= 1.0, name
    paths = write_reports(report, tmp_path)
    assert json.loads(paths["task"].read_text())["task"] == "pick_up_cup"
    assert "`pick_up_cup` | 2 | 2/2 | 2/2" in paths["markdown"].read_text()
    assert not list(tmp_path.glob(".*"))  # no staging file left behind


def test_parity_with_an_unknown_task_is_one_line_and_status_2(tmp_path, capsys):
    from pocr_bench.cli import main

    assert main(["parity", "--task", "no_such_task", "--episodes", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_task" in err[0]
    assert not list(tmp_path.iterdir())
