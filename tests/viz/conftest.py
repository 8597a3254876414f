"""The demos both the recordings' and the viewer's tests read: two of pick_up_cup, collected
once for the session with their rerun recordings."""

import subprocess
import sys

import pytest


@pytest.fixture(scope="session")
def collected(tmp_path_factory):
    root = tmp_path_factory.mktemp("viz")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "collect",
            "--task",
            "pick_up_cup",
            "--num-demos",
            "2",
            "--seed",
            "3",
            "--out",
            str(root / "demos"),
            "--image-size",
            "128",
            "--rerun",
            str(root / "rerun"),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "rerun recording(s)" in result.stdout
    return root
