"""The methods compared: every part they name is registered, their weights come from the
registries, and each is well formed."""

from pocr_bench.bench.methods import METHODS, get_method
from pocr_bench.registry import BACKENDS, POLICIES, SEGMENTERS
from pocr_bench.where.sam import SamConfig


def test_every_part_a_method_names_is_registered():
    for method in METHODS.values():
        assert method.policy in POLICIES, method.name
        if method.representation == "slots":
            assert method.where in SEGMENTERS, method.name
    assert set(BACKENDS.names()) == {"pybullet", "sapien"}
    widths = {
        name: METHODS[name].frozen_dim
        for name in ("pocr/gt-effnet", "liv", "pocr/gt-none", "scratch", "vima/gt", "state")
    }
    assert widths == {
        "pocr/gt-effnet": 1280,
        "liv": 1024,
        "pocr/gt-none": 0,
        "scratch": 0,
        "vima/gt": 0,
        "state": 0,
    }


def test_method_weights_come_from_the_registries():
    assert METHODS["pocr/sam-liv"].weights() == ["liv", SEGMENTERS.get("sam").weights]
    assert METHODS["pocr/gt-effnet"].weights() == []  # embedded: nothing to bring
    assert METHODS["liv"].weights() == ["liv"] and METHODS["state"].weights() == []


def test_every_method_is_well_formed():
    for name, method in METHODS.items():
        assert method.representation in ("slots", "flat", "state")
        assert method.policy in POLICIES
        assert get_method(name) is method

    # The SAM checkpoint a method asks for is the one its segmenter loads.
    assert get_method("pocr/sam-liv").weights() == ["liv", SamConfig().weights_name]
    assert get_method("pocr/gt-effnet").weights() == []
