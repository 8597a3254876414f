import functools
import os

import pytest

from pocr_bench.registry import BACKENDS
from pocr_bench.task.spec import task_names

TASKS = task_names()


@pytest.fixture(autouse=True, scope="session")
def _asset_cache(tmp_path_factory):
    # Tests generate assets into a private cache, so they never depend on a user's cache; the
    # Vulkan driver stays where `pocr-bench setup` installed it.
    from pocr_bench.sim import vulkan

    os.environ.setdefault("POCR_VULKAN_DIR", str(vulkan.driver_dir()))
    os.environ.setdefault("POCR_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))


@functools.cache
def _sapien_renders() -> bool:
    from pocr_bench.sim import vulkan

    return vulkan.renders()


def require_sapien():
    """Skip outside CI when SAPIEN cannot render here; in CI a missing driver is a failure."""
    if not os.environ.get("CI") and not _sapien_renders():
        pytest.skip(
            "SAPIEN finds no Vulkan driver: run `pocr-bench setup` (installs Mesa's lavapipe into the project cache)"
        )


@pytest.fixture(scope="module", params=BACKENDS.names())
def backend(request, _asset_cache):
    """Every test of the environment contract runs once per simulator."""
    if request.param == "sapien":
        require_sapien()
    return request.param


@pytest.fixture(scope="module")
def env_factory(backend):
    import pocr_bench

    made = {}

    def make(task, image_size=64):
        key = (task, image_size)
        if key not in made:
            made[key] = pocr_bench.make_env(task, backend=backend, image_size=image_size)
        return made[key]

    yield make
    for env in made.values():
        env.close()


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """One `run --preset smoke` on two workers, shared by the tests that read its folder (they
    copy it before changing anything): its folder, the finished process, and its wall time."""
    import time

    from .runs import run_smoke

    out = tmp_path_factory.mktemp("smoke")
    start = time.perf_counter()
    result = run_smoke(out, "--workers", "2")
    return out, result, time.perf_counter() - start


@pytest.fixture(scope="session")
def official_dir(tmp_path_factory):
    """A weights folder holding every official checkpoint's format with random weights, and the
    state dict each encoder's network must load."""
    from .checkpoints import OFFICIAL, save_official

    root = tmp_path_factory.mktemp("weights")
    return root, {name: save_official(name, root) for name in OFFICIAL}


# Module fixtures cheap enough to build again on another worker: an environment per task.
REBUILT_PER_WORKER = {"backend", "env_factory"}


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n``, with ``--dist loadgroup``): the tests that read the shared smoke
    run form one group, so that run is made once; a test that uses a costly module fixture runs on
    its file's worker, so that fixture is built once; every other test goes wherever a worker is
    free."""
    for item in items:
        fixtures = getattr(item, "_fixtureinfo", None)
        defs = fixtures.name2fixturedefs if fixtures else {}
        if "smoke_run" in defs:
            item.add_marker(pytest.mark.xdist_group("smoke_run"))
        elif any(d[-1].scope == "module" for name, d in defs.items() if name not in REBUILT_PER_WORKER):
            item.add_marker(pytest.mark.xdist_group(item.path.name))
