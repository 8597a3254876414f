"""The part registries: what they list, what they refuse, and the CLI that reads them."""

import copy
import pickle
import subprocess

import pytest

from pocr_bench.errors import UsageError
from pocr_bench.registry import BACKENDS, ENCODERS, POLICIES, SEGMENTERS, Registry

from .runs import cli_command


def test_registered_parts_carry_what_the_rest_needs():
    assert ENCODERS.get("effnet").output_dim == 1280 and ENCODERS.get("none").weights is None
    assert (
        SEGMENTERS.get("sam").weights.startswith("sam_vit_") and not SEGMENTERS.get("gt").proposes_background
    )
    assert "slots" in POLICIES.get("slot_mlp").inputs


def test_an_unknown_part_is_one_line_naming_the_choices():
    with pytest.raises(UsageError, match="unknown segmenter 'nope': choose one of felzenszwalb, gt, sam"):
        SEGMENTERS.get("nope")
    with pytest.raises(UsageError, match="unknown backend 'mujoco'"):
        BACKENDS.get("mujoco")


def test_an_entry_survives_a_copy():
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
