import functools
import os
import time

import pytest

import pocr_bench
from pocr_bench.demos.dataset import collect
from pocr_bench.registry import BACKENDS
from pocr_bench.sim import vulkan
from pocr_bench.task.spec import task_names
from pocr_bench.what.efficientnet import _cached

from .checkpoints import OFFICIAL, save_official
from .runs import run_smoke

TASKS = task_names()


@pytest.fixture(autouse=True, scope="session")
def _asset_cache(tmp_path_factory):
    # Tests generate assets into a private cache, so they never depend on a user's cache; the
    # Vulkan driver stays where `pocr-bench setup` installed it.
    os.environ.setdefault("POCR_VULKAN_DIR", str(vulkan.driver_dir()))
    os.environ.setdefault("POCR_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))


@functools.cache
def _sapien_renders() -> bool:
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
    out = tmp_path_factory.mktemp("smoke")
    start = time.perf_counter()
    result = run_smoke(out, "--workers", "2")
    return out, result, time.perf_counter() - start


@pytest.fixture(scope="session")
def demos(tmp_path_factory):
    """Three pick_up_cup demos at 128², read by the where, segcheck, encoding and reader tests."""
    out = tmp_path_factory.mktemp("segdemos")
    collect("pick_up_cup", num_demos=3, seed=5, out_dir=out, image_size=128, progress=False)
    return out / "pick_up_cup.h5"


@pytest.fixture(scope="session")
def official_dir(tmp_path_factory):
    """A weights folder holding every official checkpoint's format with random weights, and the
    state dict each encoder's network must load."""
    root = tmp_path_factory.mktemp("weights")
    return root, {name: save_official(name, root) for name in OFFICIAL}


@pytest.fixture
def fresh_effnets():
    """EfficientNet-Lite0 is shared per process and numerics: a test that asks for this builds its own."""
    _cached.cache_clear()
    yield
    _cached.cache_clear()


# Module fixtures cheap enough to build again on another worker: an environment per task.
REBUILT_PER_WORKER = {"backend", "env_factory"}
# Session fixtures costly enough that their readers share one worker.
SHARED_ONCE = ("smoke_run", "demos")


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``-n``, with ``--dist loadgroup``): the tests that read the shared smoke
    run form one group, so that run is made once, and so do the readers of the shared demos; a
    test that uses a costly module fixture runs on its file's worker, so that fixture is built
    once; every other test goes wherever a worker is free."""
    for item in items:
        fixtures = getattr(item, "_fixtureinfo", None)
        defs = fixtures.name2fixturedefs if fixtures else {}
        shared = next((name for name in SHARED_ONCE if name in defs), None)
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared))
        elif any(d[-1].scope == "module" for name, d in defs.items() if name not in REBUILT_PER_WORKER):
            item.add_marker(pytest.mark.xdist_group(item.path.name))
