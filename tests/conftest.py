import os

import pytest

from pocr_bench.sim.env import BACKENDS
from pocr_bench.taskspec import task_names

TASKS = task_names()


@pytest.fixture(autouse=True, scope="session")
def _asset_cache(tmp_path_factory):
    # Tests generate assets into a private cache, so they never depend on a user's cache.
    os.environ.setdefault("POCR_CACHE_DIR", str(tmp_path_factory.mktemp("cache")))


@pytest.fixture(scope="module", params=BACKENDS)
def backend(request):
    """Every test of the environment contract runs once per simulator."""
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
