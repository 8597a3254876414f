"""The methods compared: every part they name is registered, their weights come from the
registries, and the command lists them."""

import subprocess

from pocr_bench.bench.methods import METHODS
from pocr_bench.registry import BACKENDS, POLICIES, SEGMENTERS

from ..runs import cli_command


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


def test_methods_command_lists_every_method_and_part():
    result = subprocess.run(cli_command("methods"), capture_output=True, text=True, timeout=300)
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
