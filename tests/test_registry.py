"""The part registries: what they list, what they refuse, and the CLI that reads them."""

import subprocess

import pytest

from pocr_bench.bench.methods import METHODS
from pocr_bench.errors import UsageError
from pocr_bench.registry import BACKENDS, ENCODERS, POLICIES, SEGMENTERS, Registry

from .runs import cli_command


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


def test_registered_parts_carry_what_the_rest_needs():
    assert ENCODERS.get("effnet").output_dim == 1280 and ENCODERS.get("none").weights is None
    assert (
        SEGMENTERS.get("sam").weights.startswith("sam_vit_") and not SEGMENTERS.get("gt").proposes_background
    )
    assert "slots" in POLICIES.get("slot_mlp").inputs


def test_method_weights_come_from_the_registries():
    assert METHODS["pocr/sam-liv"].weights() == ["liv", SEGMENTERS.get("sam").weights]
    assert METHODS["pocr/gt-effnet"].weights() == []  # embedded: nothing to bring
    assert METHODS["liv"].weights() == ["liv"] and METHODS["state"].weights() == []


def test_an_unknown_part_is_one_line_naming_the_choices():
    with pytest.raises(UsageError, match="unknown segmenter 'nope': choose one of felzenszwalb, gt, sam"):
        SEGMENTERS.get("nope")
    with pytest.raises(UsageError, match="unknown backend 'mujoco'"):
        BACKENDS.get("mujoco")


def test_an_entry_survives_a_copy():
    import copy
    import pickle

    entry = ENCODERS.get("effnet")
    assert copy.copy(entry).output_dim == 1280 and pickle.loads(pickle.dumps(entry)).weights == "effnet"


def test_a_name_registered_twice_is_refused():
    registry = Registry("widget", "pocr_bench.registry")

    @registry.register("a")
    class First:
        pass

    with pytest.raises(ValueError, match="registered twice"):

        @registry.register("a")
        class Second:
            pass


def _cli(*args):
    return subprocess.run(cli_command(*args), capture_output=True, text=True, timeout=300)


def test_methods_command_lists_every_method_and_part():
    result = _cli("methods")
    assert result.returncode == 0, result.stderr
    for name in METHODS:
        assert f"\n{name} " in "\n" + result.stdout, name
    for line in (
        "encoders:",
        "segmenters:",
        "policies:",
        "backends: pybullet, sapien",
        "presets: smoke, default",
    ):
        assert line in result.stdout
    assert "pocr/sam-liv" in result.stdout and "SAM-LIV" in result.stdout


def test_cli_choices_come_from_the_registries(tmp_path):
    result = _cli("collect", "--task", "pick_up_cup", "--backend", "mujoco", "--out", str(tmp_path / "x"))
    assert (
        result.returncode == 2
        and result.stderr.count("\n") == 1
        and "choose one of pybullet, sapien" in result.stderr
    )
    assert not (tmp_path / "x").exists()
    weights = _cli("weights", "list", "--weights-dir", str(tmp_path))
    assert (
        weights.returncode == 0
        and "used by: encoder liv" in weights.stdout
        and "used by: segmenter sam" in weights.stdout
    )
