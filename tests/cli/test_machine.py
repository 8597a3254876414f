"""The machine commands: `methods` lists every method and part; `weights` refuses a corrupt file
or a file given as its folder, in one line."""

import subprocess

from pocr_bench.bench.methods import METHODS

from ..runs import cli_command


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


def test_weights_verify_exits_non_zero_on_a_corrupt_file(tmp_path):
    (tmp_path / "dinov2_vits14_pretrain.pth").write_bytes(b"not a checkpoint")
    result = subprocess.run(
        cli_command("weights", "verify", "--weights-dir", str(tmp_path)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    # A wrong checkpoint is bad input: exit status 2, one line naming it.
    assert result.returncode == 2 and "dinov2_vits14" in result.stderr and "corrupt" in result.stderr
    assert result.stderr.count("\n") == 1
    listed = subprocess.run(
        cli_command("weights", "list", "--weights-dir", "/etc/passwd"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert listed.returncode == 2 and listed.stderr.count("\n") == 1 and "is a file" in listed.stderr
