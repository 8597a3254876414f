"""The LeRobot export, read by LeRobot itself (in its own environment, as users run it), and the
environment it is read in: where its Python is found, who may use it."""

import json
import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from pocr_bench.demos.dataset import collect
from pocr_bench.demos.export import default_lerobot_environment, lerobot_python, make_lerobot_environment
from pocr_bench.errors import UsageError

CLIENT = Path(__file__).parents[1] / "lerobot_client.py"


@pytest.fixture(scope="module")
def lerobot_env():
    python = default_lerobot_environment() / "bin" / "python"
    if not python.is_file():
        why = f"no LeRobot environment at {python.parent.parent}: make it with `pocr-bench lerobot-env`"
        if os.environ.get("CI") == "true":
            pytest.fail(why)  # CI makes it (.ci/run): its absence there is a failure, not a skip
        pytest.skip(why)
    return python


@pytest.mark.slow
def test_an_export_loads_in_lerobot_frame_for_frame_and_act_trains_on_it(lerobot_env, tmp_path):
    collect("close_box", 3, seed=1, out_dir=tmp_path, image_size=32, progress=False)
    demos, out = tmp_path / "close_box.h5", tmp_path / "lerobot"
    # As another checkout on this machine leaves the shared environment: seeing its packages.
    for link in lerobot_env.parent.parent.glob("lib/python*/site-packages/pocr_bench_project.pth"):
        link.write_text(str(tmp_path / "another-checkout" / "site-packages") + "\n")
    export = subprocess.run(
        [sys.executable, "-m", "pocr_bench.cli", "export", str(demos), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert export.returncode == 0, export.stderr
    assert "3 episodes" in export.stdout
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 2
    assert info["features"]["observation.segmentation"]["object_ids"] == {"1": "box", "2": "robot"}
    assert json.loads((out / "meta" / "pocr_bench.json").read_text())["fps"].startswith("nominal")

    client = subprocess.run(
        [str(lerobot_env), str(CLIENT), str(demos), str(out), "pocr-bench/close_box", "3"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"},
    )
    assert client.returncode == 0, client.stderr[-3000:]
    summary = json.loads(client.stdout.strip().splitlines()[-1])
    assert summary["episodes"] == 3 and summary["frames"] == info["total_frames"]
    assert summary["task"] == "Close the lid of a box that stands open."
    losses = summary["act_losses"]
    assert len(losses) == 3 and all(loss == loss and loss < 1e3 for loss in losses)  # finite


def test_an_export_refuses_a_used_folder_and_a_damaged_file(tmp_path):
    used = tmp_path / "used"
    used.mkdir()
    (used / "keep.txt").write_text("mine")
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(200))
    for args, needle in (
        ([str(damaged), str(used)], "is not an empty folder"),
        ([str(damaged), str(tmp_path / "new")], "is not a readable HDF5 demo file"),
    ):
        result = subprocess.run(
            [sys.executable, "-m", "pocr_bench.cli", "export", *args],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr
    assert [p.name for p in used.iterdir()] == ["keep.txt"] and not (tmp_path / "new").exists()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def test_an_environment_made_by_another_checkout_sees_this_one_s_packages(tmp_path):
    """Its .pth file named the other checkout's site-packages (gone, or of other versions): the
    export's writer then found no h5py. Asking for the environment again relinks it."""
    folder = tmp_path / "lerobot-env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(folder)], check=True)
    [site] = folder.glob("lib/python*/site-packages")
    link = site / "pocr_bench_project.pth"
    link.write_text("/elsewhere/.venv/lib/python3.11/site-packages\n")
    with pytest.raises(UsageError, match="holds no LeRobot environment"):  # LeRobot is not in it
        make_lerobot_environment(folder)
    assert link.read_text() == sysconfig.get_paths()["purelib"] + "\n"
    seen = subprocess.run(
        [str(folder / "bin" / "python"), "-c", "import h5py"], capture_output=True, text=True
    )
    assert seen.returncode == 0, seen.stderr


def test_a_relative_lerobot_python_is_the_file_given_not_one_on_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "python3").write_text("#!/bin/sh\n")
    assert lerobot_python("./python3") == tmp_path / "python3"
    with pytest.raises(UsageError, match=f"no Python at {tmp_path / 'elsewhere'}"):
        lerobot_python("elsewhere")
