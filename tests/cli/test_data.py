"""The data commands (tasks, collect, view): what they print, and a bad input as one line and
exit status 2."""

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from pocr_bench.cli import main
from pocr_bench.task.spec import task_names

from ..runs import run_cli


def test_a_missing_tasks_folder_is_one_line(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "pocr_bench.cli", "tasks"],
        capture_output=True,
        text=True,
        timeout=120,
        env=__import__("os").environ | {"POCR_TASKS_DIR": str(tmp_path / "nowhere")},
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "POCR_TASKS_DIR" in result.stderr


def test_view_refuses_a_file_that_is_no_recording(tmp_path):
    garbage = tmp_path / "garbage.rrd"
    garbage.write_bytes(bytes(range(256)))
    result = run_cli("view", str(garbage))
    assert (
        result.returncode == 2 and result.stderr.count("\n") == 1 and "not a rerun recording" in result.stderr
    )


def test_tasks_command_lists_everything_without_torch():
    code = (
        "import sys; from pocr_bench.cli import main; rc = main(['tasks']);"
        "assert rc == 0; assert 'torch' not in sys.modules and 'pybullet' not in sys.modules, 'heavy import'"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    for name in task_names():
        assert name in result.stdout
    assert "randomization:" in result.stdout and "success:" in result.stdout


@pytest.mark.parametrize(
    "edit,needle",
    [
        # Objects spawned beyond the arm's reach: every placement is drawn again, in vain.
        (lambda t: t.replace("x = [0.42, 0.52]", "x = [1.9, 1.95]"), "out of the arm's reach"),
        # Objects behind the arm, within its reach but out of the camera's view.
        (lambda t: t.replace("x = [0.42, 0.52]", "x = [-0.45, -0.4]"), "keep the spawn regions in view"),
        # A success the expert can never meet: more than the lid's whole travel.
        (
            lambda t: t.replace("more_than_rad = 2.6", "more_than_rad = 6.2"),
            "check the task's success conditions and expert waypoints",
        ),
    ],
    ids=["out of reach", "out of view", "expert never succeeds"],
)
def test_a_task_that_no_episode_can_use_is_one_line_naming_the_file(tmp_path, edit, needle):
    """Found only when episodes run, but still the task file's problem: one line naming it, exit 2."""
    path = tmp_path / "broken_box.toml"
    path.write_text(edit((Path(__file__).parents[2] / "tasks" / "close_box.toml").read_text()))
    result = run_cli(
        "collect",
        "--task",
        str(path),
        "--num-demos",
        "1",
        "--image-size",
        "32",
        "--out",
        str(tmp_path / "d"),
        "--no-progress",
    )
    assert result.returncode == 2, result.stderr[-1500:]
    lines = [line for line in result.stderr.splitlines() if not line.startswith("pybullet build time")]
    assert len(lines) == 1 and str(path) in lines[0] and needle in lines[0], result.stderr
    assert not (tmp_path / "d").exists() or not any((tmp_path / "d").iterdir())


def test_a_printed_hint_quotes_a_path_with_spaces(tmp_path, capsys):
    """The command a hint prints runs as printed, whatever the path holds."""
    folder = tmp_path / "my recordings"
    folder.mkdir()
    assert main(["view", str(folder)]) == 2
    line = capsys.readouterr().err.strip()
    command = line.split("`")[1]
    assert shlex.split(command) == ["pocr-bench", "collect", "--rerun", str(folder)]
