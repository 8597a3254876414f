"""The check commands (segcheck, parity): a bad input is one line and exit status 2."""

import subprocess
import sys

from pocr_bench.cli import main

from ..runs import cli_command


def test_segcheck_bad_input_is_one_line(tmp_path):
    missing = subprocess.run(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "segcheck",
            "--data",
            str(tmp_path / "no.h5"),
            "--where",
            "gt",
        ],
        capture_output=True,
        text=True,
    )
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1 and "does not exist" in missing.stderr
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    bad = subprocess.run(
        cli_command("segcheck", "--data", str(junk), "--where", "gt"),
        capture_output=True,
        text=True,
    )
    assert (
        bad.returncode == 2
        and "not a readable HDF5 demo file" in bad.stderr
        and "Traceback" not in bad.stderr
    )


def test_parity_with_an_unknown_task_is_one_line_and_status_2(tmp_path, capsys):
    assert main(["parity", "--task", "no_such_task", "--episodes", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_task" in err[0]
    assert not list(tmp_path.iterdir())
