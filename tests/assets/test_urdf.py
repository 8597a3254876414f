"""The procedural objects written as URDF load in PyBullet."""

import pybullet as pb
import pytest

from pocr_bench.assets import GENERATORS, build_asset, write_urdf

GREY = (0.5, 0.5, 0.5, 1.0)


@pytest.mark.parametrize("kind", sorted(GENERATORS))
def test_every_asset_loads(kind):
    model = build_asset(kind, GREY, {})
    client = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(
            str(write_urdf(model, kind)), useFixedBase=model.fixed_base, physicsClientId=client
        )
        assert pb.getNumJoints(body, physicsClientId=client) == len(model.links) - 1
        low, high = pb.getAABB(body, physicsClientId=client)
        assert all(hi > lo for lo, hi in zip(low, high))
    finally:
        pb.disconnect(client)
