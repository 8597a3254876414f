"""The kinds of representation: each method's kind, and the policy inputs its arrays become."""

import numpy as np

from pocr_bench.bench.methods import METHODS, get_method
from pocr_bench.learn.kinds import REPRESENTATIONS, Flat, Scratch, Slots, State, kind_of
from pocr_bench.learn.method import Method


def test_each_method_s_kind_follows_its_representation_and_scratch_its_what():
    assert isinstance(get_method("state").kind, State) and isinstance(get_method("effnet").kind, Flat)
    assert isinstance(get_method("scratch").kind, Scratch)
    assert isinstance(get_method("pocr/gt-scratch").kind, Slots)  # a learned "what" of slots is still slots
    for method in METHODS.values():
        assert method.representation in REPRESENTATIONS and kind_of(method) is method.kind
    assert repr(kind_of(Method("m", "flat", "scratch"))) == "<representation scratch>"
    assert not State.reads_frames and not State.uses_encoder and Slots.has_slots and not Flat.has_slots


def test_each_kind_gives_the_policy_its_own_arrays():
    rgb = np.zeros((2, 8, 8, 3), np.uint8)
    features = np.ones((2, 5), np.float32)
    assert Flat().policy_arrays({"features": features, "other": 1}, rgb) == {"features": features}
    assert State().policy_arrays({"features": features}, rgb) == {"features": features}
    assert Scratch().policy_arrays({}, rgb)["rgb"] is rgb
    arrays = {
        "embeddings": np.ones((2, 3, 4), np.float32),
        "locations": np.zeros((2, 3, 2), np.float32),
        "valid": np.array([[True, True, False]] * 2),
    }
    slots = Slots().policy_arrays(arrays, rgb)
    assert set(slots) == {"slots"} and slots["slots"].shape[:2] == (2, 3)
    masks = np.zeros((2, 3, 8, 8), bool)
    assert set(Slots().policy_arrays(arrays | {"masks": masks}, rgb)) == {"slots", "rgb", "masks"}
