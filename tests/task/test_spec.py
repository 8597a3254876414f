from pathlib import Path

import pytest

from pocr_bench.bench.paper import TASKS as PAPER_TASKS
from pocr_bench.bench.presets import Job
from pocr_bench.bench.rows import row_path, task_label
from pocr_bench.errors import UsageError
from pocr_bench.task.spec import (
    TaskFileError,
    generalisation_variant,
    load_task,
    task_dict,
    task_names,
    tasks_dir,
)

from ..runs import run_cli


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


def test_a_task_file_outside_the_tasks_folder_keeps_its_demos_in_the_run_folder(tmp_path):
    path = tmp_path / "elsewhere" / "my_box.toml"
    path.parent.mkdir()
    path.write_text(BASE)
    assert task_label(str(path)) == "close_box"
    assert row_path(tmp_path / "run", Job(str(path), "state", 0, 4)).parent == tmp_path / "run" / "rows"


def test_malformed_task_file_on_the_cli(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(MALFORMED[1][1])
    result = run_cli("collect", "--task", str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "colour_scheme" in result.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_fields_added_later_leave_a_task_that_does_not_use_them_as_it_was():
    """A task file without a [placement] or min_distance parses to the same definition as before
    those fields existed, so the hashes of its runs and the digest of its demos stay."""
    assert "placement" not in task_dict("close_box") and "min_distance" not in task_dict("close_box")
    assert task_dict("pick_up_cup")["placement"]["yaw_deg"] == (-180.0, 180.0)
    assert task_dict("pick_up_cup")["min_distance"] == 0.1
