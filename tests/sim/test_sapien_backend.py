"""The SAPIEN backend: a fresh scene per episode, the robot parsed once. The environment contract
itself runs on SAPIEN in test_env.py and test_keyframes.py."""

import pocr_bench
from pocr_bench.assets import urdf

from ..conftest import require_sapien


def test_a_scene_per_episode_reuses_the_robot_parsed_once(monkeypatch):
    """Each episode gets a fresh PhysX scene (determinism), but the Panda's URDF is parsed and
    the objects' inertias fitted once per backend: they were two thirds of a scene's build."""
    require_sapien()
    from sapien.wrapper.urdf_loader import URDFLoader  # noqa: PLC0415 - after the Vulkan driver check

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
