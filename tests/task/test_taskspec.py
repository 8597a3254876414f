import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pocr_bench.bench.paper import TASKS as PAPER_TASKS
from pocr_bench.errors import UsageError
from pocr_bench.task.spec import (
    CONDITIONS,
    TaskFileError,
    generalisation_variant,
    load_task,
    task_names,
    tasks_dir,
)
from pocr_bench.task.success import CONDITION_FUNCTIONS


def test_the_papers_tasks_exist_and_every_task_file_loads():
    assert set(PAPER_TASKS) <= set(task_names())
    for name in task_names():
        spec = load_task(name)
        assert spec.name == name
        assert spec.description and spec.randomization and spec.success_text
        assert spec.expert and spec.success


def test_a_variant_declares_the_task_it_tests_generalisation_of(tmp_path, monkeypatch):
    assert generalisation_variant("pick_up_cup") == "pick_up_cup_novel_distractors"
    assert generalisation_variant("close_box") is None
    assert load_task("pick_up_cup").generalises is None  # the role is not inherited back
    for name in ("pick_up_cup", "pick_up_cup_novel_distractors"):
        (tmp_path / f"{name}.toml").write_text((tasks_dir() / f"{name}.toml").read_text())
    (tmp_path / "second_variant.toml").write_text(
        'extends = "pick_up_cup_novel_distractors"\nname = "second_variant"\ngeneralises = "pick_up_cup"\n'
    )
    monkeypatch.setenv("POCR_TASKS_DIR", str(tmp_path))
    with pytest.raises(UsageError, match="at most one generalisation variant"):
        generalisation_variant("pick_up_cup")


def test_vocabulary_is_implemented_once():
    assert set(CONDITIONS) == set(CONDITION_FUNCTIONS)


def test_variant_extends_its_base():
    base, variant = load_task("pick_up_cup"), load_task("pick_up_cup_novel_distractors")
    assert variant.object_names == base.object_names + ["carrot", "banana"]
    assert variant.success == base.success and variant.expert == base.expert
    assert variant.color_palettes == base.color_palettes
    text = (tasks_dir() / "pick_up_cup_novel_distractors.toml").read_text()
    assert "[[expert]]" not in text and "[[success]]" not in text


def test_distractor_palette_is_rlbenchs_other_nineteen_colours():
    """rlbench/const.py's 20 colours: the target is red (1, 0, 0), the distractor any other."""
    (palette,) = load_task("pick_up_cup").color_palettes
    target = load_task("pick_up_cup").object("target_cup").color
    assert target[:3] == (1.0, 0.0, 0.0) and len(palette.colors) == 19 == len(set(palette.colors))
    assert target not in palette.colors


def test_task_by_path(tmp_path):
    path = tmp_path / "copy.toml"
    path.write_text((tasks_dir() / "close_box.toml").read_text())
    assert load_task(str(path)).name == "close_box"


BASE = (Path(__file__).parents[2] / "tasks" / "close_box.toml").read_text()

MALFORMED = [
    ("syntax", BASE.replace('name = "close_box"', 'name = "close_box'), "syntax"),
    ("unknown field", BASE + '\ncolour_scheme = "x"\n', "colour_scheme"),
    ("wrong type", BASE.replace("max_keyframes = 7", 'max_keyframes = "seven"'), "max_keyframes"),
    (
        "condition object",
        BASE.replace('joint_moved = { object = "box"', 'joint_moved = { object = "crate"'),
        "success[0].joint_moved.object",
    ),
    (
        "waypoint frame",
        BASE.replace('frame = "box"\nxyz = [0.27, 0.0, 0.3]', 'frame = "crate"\nxyz = [0.27, 0.0, 0.3]'),
        "expert[0].frame",
    ),
    ("bad range", BASE.replace("x = [0.42, 0.52]", "x = [0.52, 0.42]"), "objects[0].spawn.x"),
    ("unknown asset", BASE.replace('asset = "hinged_box"', 'asset = "crate"'), "objects[0].asset"),
    (
        "unknown joint",
        BASE.replace("joints = { lid = 2.617994 }", "joints = { door = 1.0 }"),
        "objects[0].joints.door",
    ),
    # Values no tabletop scene has: each names its field instead of changing the task or crashing.
    (
        "negative size",
        BASE.replace("params = { max_open_deg = 150 }", "params = { max_open_deg = 150, wall = -0.006 }"),
        "objects[0].params.wall",
    ),
    (
        "zero size",
        BASE.replace(
            "params = { max_open_deg = 150 }", "params = { max_open_deg = 150, size = [0.0, 0.12, 0.08] }"
        ),
        "objects[0].params.size",
    ),
    (
        "huge size",
        BASE.replace(
            "params = { max_open_deg = 150 }", "params = { max_open_deg = 150, size = [1e300, 0.12, 0.08] }"
        ),
        "objects[0].params.size",
    ),
    ("nan spawn", BASE.replace("x = [0.42, 0.52]", "x = [nan, 0.52]"), "objects[0].spawn.x"),
    ("infinite spawn", BASE.replace("x = [0.42, 0.52]", "x = [0.42, inf]"), "objects[0].spawn.x"),
    (
        "huge clearance",
        BASE.replace("max_keyframes = 7", "max_keyframes = 7\nmin_clearance = 1e308"),
        "min_clearance",
    ),
    ("zero keyframes", BASE.replace("max_keyframes = 7", "max_keyframes = 0"), "max_keyframes"),
    (
        "joint moved from a range",
        BASE.replace("joints = { lid = 2.617994 }", "joints = { lid = [2.0, 2.6] }"),
        "success[0].joint_moved.joint",
    ),
    (
        "joint moved by nothing",
        BASE.replace("more_than_rad = 2.6", "more_than_rad = 0.0"),
        "success[0].joint_moved.more_than_rad",
    ),
    (
        "negative distance",
        BASE.replace("max_keyframes = 7", "max_keyframes = 7\nmin_distance = -0.1"),
        "min_distance",
    ),
    (
        "negative friction",
        BASE.replace('asset = "hinged_box"', 'asset = "hinged_box"\nfriction = -1.0'),
        "objects[0].friction",
    ),
]
CUP = (Path(__file__).parents[2] / "tasks" / "pick_up_cup.toml").read_text()
MALFORMED += [
    (
        "negative radius",
        CUP.replace('asset = "cup"', 'asset = "cup"\nparams = { radius = -0.03 }', 1),
        "objects[0].params.radius",
    ),
    ("negative lift", CUP.replace("height = 0.025", "height = -0.025"), "success[1].lifted.height"),
    ("placement's bad range", CUP.replace("x = [0.45, 0.55]", "x = [0.55, 0.45]"), "placement.x"),
    (
        "placement's nan yaw",
        CUP.replace("yaw_deg = [-180, 180]\n\n#", "yaw_deg = [nan, 180]\n\n#", 1),
        "placement.yaw_deg",
    ),
    ("placement's unknown field", CUP.replace("[placement]\n", "[placement]\nz = 0.1\n"), "placement"),
    # The name is a file name's stem: none that leaves the demo folder, hides a file or holds a NUL.
    ("name with a parent", BASE.replace('name = "close_box"', 'name = "../escaped"'), "not a plain name"),
    ("name with a folder", BASE.replace('name = "close_box"', 'name = "sub/dir"'), "not a plain name"),
    ("empty name", BASE.replace('name = "close_box"', 'name = ""'), "not a plain name"),
    ("name with a NUL", BASE.replace('name = "close_box"', 'name = "a\\u0000b"'), "not a plain name"),
]


@pytest.mark.parametrize("case,text,field", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_task_names_file_and_field(tmp_path, case, text, field):
    path = tmp_path / "broken.toml"
    path.write_text(text)
    with pytest.raises(TaskFileError) as error:
        load_task(str(path))
    assert str(path) in str(error.value)
    assert field in str(error.value)


def test_non_utf8_task_file_names_the_encoding(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE.replace("Close the lid", "Ferme le couvercle \xe9").encode("latin-1"))
    with pytest.raises(TaskFileError, match="not UTF-8"):
        load_task(str(path))


@pytest.mark.skipif(__import__("os").geteuid() == 0, reason="root reads files whatever their permissions")
def test_unreadable_task_file_names_the_permission(tmp_path):
    path = tmp_path / "locked.toml"
    path.write_text(BASE)
    path.chmod(0)
    with pytest.raises(TaskFileError, match="cannot be read"):
        load_task(str(path))


def test_a_variant_of_a_broken_base_names_the_base(tmp_path):
    (tmp_path / "base.toml").write_text(CUP.replace("height = 0.025", "height = -0.025"))
    child = tmp_path / "child.toml"
    child.write_text('extends = "base"\nname = "child"\n')
    with pytest.raises(TaskFileError) as error:
        load_task(str(child))
    assert (
        str(child) in str(error.value)
        and "its base is broken" in str(error.value)
        and str(tmp_path / "base.toml") in str(error.value)
    )


def test_a_missing_tasks_folder_is_one_line(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "pocr_bench.cli", "tasks"],
        capture_output=True,
        text=True,
        timeout=120,
        env=__import__("os").environ | {"POCR_TASKS_DIR": str(tmp_path / "nowhere")},
    )
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "POCR_TASKS_DIR" in result.stderr


def _cli(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "pocr_bench.cli", *args], capture_output=True, text=True, timeout=120, env=env
    )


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
    ],
)
def test_bad_cli_input_is_one_line_and_exit_2(args, needle):
    result = _cli(*args)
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
    result = _cli("run", "--preset", "smoke", "--out", str(out))
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert f"cannot write in {out / 'rows'}" in result.stderr
    (out / "rows").unlink()
    (out / "cache").symlink_to(tmp_path / "gone")
    result = _cli("run", "--preset", "smoke", "--out", str(out))
    assert result.returncode == 2 and "is a symlink to" in result.stderr and "does not exist" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["cache"]  # no lock, no manifest, no demos

    dangling = tmp_path / "cache-link"
    dangling.symlink_to(tmp_path / "nowhere")
    result = _cli(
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
    result = _cli("run", "--preset", "smoke", "--out", str(out), "--report-dir", str(report))
    assert result.returncode == 2 and result.stderr.count("\n") == 1
    assert not out.exists() and report.read_text() == ""  # no manifest entry, no demos, nothing


def test_view_refuses_a_file_that_is_no_recording(tmp_path):
    garbage = tmp_path / "garbage.rrd"
    garbage.write_bytes(bytes(range(256)))
    result = _cli("view", str(garbage))
    assert (
        result.returncode == 2 and result.stderr.count("\n") == 1 and "not a rerun recording" in result.stderr
    )


def test_a_task_file_outside_the_tasks_folder_keeps_its_demos_in_the_run_folder(tmp_path):
    from pocr_bench.bench.presets import Job
    from pocr_bench.bench.rows import row_path, task_label

    path = tmp_path / "elsewhere" / "my_box.toml"
    path.parent.mkdir()
    path.write_text(BASE)
    assert task_label(str(path)) == "close_box"
    assert row_path(tmp_path / "run", Job(str(path), "state", 0, 4)).parent == tmp_path / "run" / "rows"


def test_malformed_task_file_on_the_cli(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(MALFORMED[1][1])
    result = _cli("collect", "--task", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "colour_scheme" in result.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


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
    result = _cli(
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


def test_fields_added_later_leave_a_task_that_does_not_use_them_as_it_was():
    """A task file without a [placement] or min_distance parses to the same definition as before
    those fields existed, so the hashes of its runs and the digest of its demos stay."""
    from pocr_bench.task.spec import task_dict

    assert "placement" not in task_dict("close_box") and "min_distance" not in task_dict("close_box")
    assert task_dict("pick_up_cup")["placement"]["yaw_deg"] == (-180.0, 180.0)
    assert task_dict("pick_up_cup")["min_distance"] == 0.1


def test_a_command_given_a_finished_runs_folder_refuses_what_it_cannot_do_in_one_line(tmp_path):
    """`explain` with an unknown method among known ones, and `run --report-only` in a folder no
    sweep has run in: exit 2 and one line saying what is wrong, nothing written."""

    out = tmp_path / "run"
    (out / "rows").mkdir(parents=True)
    committed = json.loads((Path(__file__).parents[2] / "reports" / "default" / "rows.json").read_text())
    row = next(r for r in committed if r["method"] == "state" and r["demos"] == 25)
    (out / "rows" / "pick_up_cup__state__seed0__demos25.json").write_text(json.dumps(row))
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    explain = _cli("explain", "--methods", "nosuch/method", "state", "--out", str(out), "--report-only")
    assert explain.returncode == 2 and explain.stderr.count("\n") == 1
    assert "unknown method 'nosuch/method'" in explain.stderr
    report = _cli("run", "--methods", "state", "--out", str(out), "--report-only")
    assert report.returncode == 2 and report.stderr.count("\n") == 1
    assert "has no manifest.json: no sweep has run in it yet" in report.stderr, report.stderr
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before


def test_a_relative_lerobot_python_is_the_file_given_not_one_on_path(tmp_path, monkeypatch):
    from pocr_bench.demos.export import lerobot_python

    monkeypatch.chdir(tmp_path)
    (tmp_path / "python3").write_text("#!/bin/sh\n")
    assert lerobot_python("./python3") == tmp_path / "python3"
    with pytest.raises(UsageError, match=f"no Python at {tmp_path / 'elsewhere'}"):
        lerobot_python("elsewhere")
