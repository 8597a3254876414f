"""A keyframe env's state vector: its layout follows the task alone, and packs and unpacks."""

from types import SimpleNamespace

import numpy as np

from pocr_bench.sim.state import SCALARS, StateCodec


def _codec(drops=0):
    task = SimpleNamespace(
        object_names=["box", "cup"], pouring=SimpleNamespace(drops=drops) if drops else None
    )
    models = {"box": SimpleNamespace(joint_names=["lid"]), "cup": SimpleNamespace(joint_names=[])}
    return StateCodec(task, models)


def test_the_layout_is_contiguous_and_sized_by_the_task_s_objects_and_drops():
    codec = _codec()
    parts = sorted((start, stop) for key, (start, stop) in codec.layout.items() if key != "size")
    assert parts[0][0] == 0 and all(a[1] == b[0] for a, b in zip(parts, parts[1:]))
    assert codec.layout["box/joint_q"] == (
        codec.layout["box/velocity"][1],
        codec.layout["box/velocity"][1] + 1,
    )
    assert codec.layout["cup/joint_q"][0] == codec.layout["cup/joint_q"][1]  # a cup has no joints
    scalars_robot_and_targets = len(SCALARS) + 9 + 9 + 7 + 7
    assert codec.size == scalars_robot_and_targets + (7 + 6 + 2 + 3 + 4) + (7 + 6 + 3 + 4)
    assert _codec(drops=5).size == codec.size + 30


def test_a_packed_state_unpacks_to_its_parts_and_names_its_scalars():
    codec = _codec(drops=2)
    rng = np.random.default_rng(0)
    parts = {key: rng.random(stop - start) for key, (start, stop) in codec.layout.items() if key != "size"}
    state = codec.pack(parts)
    unpacked = codec.unpack(state)
    for key, values in parts.items():
        np.testing.assert_array_equal(unpacked[key], values)
    assert [unpacked[name] for name in SCALARS] == list(parts["scalars"])
    unpacked["robot_q"][:] = 0
    assert state[slice(*codec.layout["robot_q"])].any()  # the parts are copies
    without_drops = codec.pack({k: v for k, v in parts.items() if k != "drops"})
    assert not without_drops[slice(*codec.layout["drops"])].any()
