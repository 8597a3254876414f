"""The backend contract: each simulator answers every call, and the scene's parking row is out
of the table's way."""

import numpy as np
import pytest

from pocr_bench.registry import BACKENDS
from pocr_bench.sim.base import (
    ARM_JOINTS,
    HOME_ARM,
    PARK_Z,
    ROBOT_DOF,
    TABLE_CENTRE,
    TABLE_HALF,
    Backend,
    drop_parking,
    object_parking,
)


@pytest.mark.parametrize("name", BACKENDS.names())
def test_every_backend_implements_the_whole_contract(name):
    target = BACKENDS.get(name).target
    assert issubclass(target, Backend) and not target.__abstractmethods__


def test_parked_bodies_sit_apart_and_far_from_the_table():
    slots = [object_parking(i) for i in range(8)] + [drop_parking(i) for i in range(8)]
    assert len({tuple(s) for s in slots}) == len(slots)
    table_edge = TABLE_CENTRE[0] + TABLE_HALF[0]
    assert all(x > table_edge + 5 and z == PARK_Z for x, _, z in slots)
    assert HOME_ARM.shape == (ARM_JOINTS,) and ROBOT_DOF == ARM_JOINTS + 2
    assert np.isfinite(HOME_ARM).all()
