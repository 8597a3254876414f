"""Programs pocr-bench starts die with it, even when it is killed by SIGKILL; and what a killed
make of LeRobot's environment left is known for what it is."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from pocr_bench.demos.export import MAKING, _left_half_made, make_lerobot_environment
from pocr_bench.errors import UsageError


def _gone(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state == "Z"


@pytest.mark.skipif(sys.platform != "linux", reason="the parent-death signal is Linux's")
def test_a_child_dies_with_its_parent_killed_by_sigkill(tmp_path):
    pid_file = tmp_path / "child.pid"
    parent = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(
                f"""
                import subprocess, sys
                from pocr_bench.children import die_with_parent
                sleeping = [sys.executable, "-c", "import time; time.sleep(120)"]
                child = subprocess.Popen(sleeping, preexec_fn=die_with_parent)
                open({str(pid_file)!r}, "w").write(str(child.pid))
                child.wait()
                """
            ),
        ]
    )
    deadline = time.time() + 60
    while time.time() < deadline and not (pid_file.exists() and pid_file.read_text()):
        time.sleep(0.05)
    child = int(pid_file.read_text())
    assert not _gone(child)
    os.kill(parent.pid, signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 10
    while time.time() < deadline and not _gone(child):
        time.sleep(0.05)
    assert _gone(child)


def test_an_environment_whose_make_was_killed_is_told_from_one_being_made(tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    folder = tmp_path / "lerobot-env"
    folder.mkdir()
    assert not _left_half_made(folder)  # no marker: someone else's folder, never removed
    (folder / MAKING).write_text(dead.stdout.strip())
    assert _left_half_made(folder)
    (folder / MAKING).write_text(str(os.getpid()))  # being made by a live process: left alone
    (folder / "bin").mkdir()
    assert not _left_half_made(folder)
    with pytest.raises(UsageError, match="is not empty and holds no LeRobot environment"):
        make_lerobot_environment(folder)
    assert (folder / "bin").is_dir()
