"""The command line's values and output places: each bad one is one line and exit status 2,
before any work."""

import os

import pytest

from ..runs import run_cli


@pytest.mark.parametrize(
    "args,needle",
    [
        (["collect", "--task", "no_such_task"], "unknown task 'no_such_task'"),
        (["collect", "--task", "close_box", "--num-demos", "0"], "--num-demos"),
        (["collect", "--task", "close_box", "--image-size", "9000"], "image size"),
        (["collect", "--task", "close_box", "--backend", "mujoco"], "--backend"),
        (["collect", "--task", "missing/file.toml"], "does not exist"),
        (["fly"], "invalid choice"),
        (["collect", "--task", "close_box", "--seed", "99999999999999999999"], "a seed is in 0.."),
        (["collect", "--task", "close_box", "--out", "/etc/hostname"], "is a file"),
        (["collect", "--task", "close_box", "--report-json", "/tmp"], "is a folder"),
        (["collect", "--task", "close_box", "--out", "/etc/hostname/demos"], "is a file, so no folder"),
        (["run", "--preset", "smoke", "--out", "/proc/pocr-bench-run"], "cannot write in /proc"),
        (
            ["run", "--preset", "smoke", "--report-dir", "/etc/hostname"],
            "/etc/hostname is a file, not a folder",
        ),
        (["run", "--preset", "smoke", "--out", "/tmp/" + "r" * 240], "leaves no room for its staging name"),
        (
            ["collect", "--task", "close_box", "--report-json", "/tmp/" + "j" * 240 + ".json"],
            "no room for its staging",
        ),
        (
            ["segcheck", "--data", "x.h5", "--where", "gt", "--report-json", "/proc/1/report.json"],
            "cannot write in /proc/1",
        ),
        (["diagnose", "--data", "x.h5", "--method", "state", "--report-json", "/tmp"], "is a folder"),
        (
            ["run", "--preset", "smoke", "--set", "train.steps=-3"],
            "train.steps = -3: must be in 1..100,000,000",
        ),
        (
            ["run", "--preset", "smoke", "--set", "data.image_size=16"],
            "data.image_size = 16: must be in 32..1,024",
        ),
        (["collect", "--task", "close_box", "--image-size", "16"], "image size must be in 32..1024"),
        (["run", "--preset", "smoke", "--set", "where.feature_stride=7"], "must be 8, 16 or 32"),
        (
            ["run", "--preset", "smoke", "--set", "where.max_mask_overlap=-1"],
            "where.max_mask_overlap = -1.0: must be in 0.0..1.0",
        ),
        (["run", "--preset", "smoke", "--set", "compute.threads=99999999999999999999"], "compute.threads = "),
        (
            ["run", "--preset", "supplement", "--demo-counts", "30", "--out", "/tmp/pocr-bench-never-made"],
            "--demo-counts 30: not a demo count of the supplement preset; its ablation's are 10, 25, 50",
        ),
        (["run", "--preset", "supplement", "--demo-counts", "0"], "--demo-counts"),
    ],
)
def test_bad_cli_input_is_one_line_and_exit_2(args, needle):
    result = run_cli(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], result.stderr
    assert "Traceback" not in result.stderr


def test_output_places_are_checked_below_the_folder_and_through_symlinks(tmp_path):
    """Before any work: a run folder's existing sub-folders, a symlink to nowhere as the cache or
    as an output, each one line and exit 2 (before, they failed after training, or in the middle)."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "rows").symlink_to("/proc/self")  # a folder that takes no file, as a read-only one
    result = run_cli("run", "--preset", "smoke", "--out", str(out))
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert f"cannot write in {out / 'rows'}" in result.stderr
    (out / "rows").unlink()
    (out / "cache").symlink_to(tmp_path / "gone")
    result = run_cli("run", "--preset", "smoke", "--out", str(out))
    assert result.returncode == 2 and "is a symlink to" in result.stderr and "does not exist" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["cache"]  # no lock, no manifest, no demos

    dangling = tmp_path / "cache-link"
    dangling.symlink_to(tmp_path / "nowhere")
    result = run_cli(
        "collect",
        "--task",
        "close_box",
        "--out",
        str(tmp_path / "d"),
        env={**os.environ, "POCR_CACHE_DIR": str(dangling)},
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "set POCR_CACHE_DIR to a writable folder" in result.stderr
    assert not (tmp_path / "d").exists()


def test_bad_output_paths_write_nothing(tmp_path):
    report = tmp_path / "a-file"
    report.write_text("")
    out = tmp_path / "run"
    result = run_cli("run", "--preset", "smoke", "--out", str(out), "--report-dir", str(report))
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert not out.exists() and report.read_text() == ""  # no manifest entry, no demos, nothing
