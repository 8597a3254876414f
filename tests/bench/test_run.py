"""One run of a sweep: the demo file it reuses must match, rollouts get the demos' keyframes, a
run without its weights is a skipped row, and its thread count reaches every library."""

import json
import pickle
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info, threadpool_limits

from pocr_bench.bench.presets import PRESETS, Job
from pocr_bench.bench.rows import config_hash, row_path
from pocr_bench.bench.run import (
    PendingRun,
    _one_line,
    check_demo_file,
    ensure_demos,
    keyframe_budget,
    run_one,
    use_threads,
    with_keyframe_budget,
)
from pocr_bench.demos.keyframes import KEYFRAME_RULE
from pocr_bench.errors import UsageError
from pocr_bench.task.spec import task_digest


def test_a_reused_demo_file_must_match_the_configuration(tmp_path):
    preset = PRESETS["smoke"]
    job = Job("pick_up_cup", "effnet", 0, 4)

    good = {
        "task": "pick_up_cup",
        "seed": 0,
        "image_size": 128,
        "keyframe_rule": KEYFRAME_RULE,
        "task_digest": task_digest("pick_up_cup"),
    }
    check_demo_file(good, 4, tmp_path / "d.h5", preset, job)
    # Demos of the task before an edit of its file (or of a file that recorded no digest) are
    # refused: the run's hash names the task as it is now, so old demos would train it silently.
    edited = tmp_path / "tasks" / "pick_up_cup.toml"
    edited.parent.mkdir()
    edited.write_text(
        (Path(__file__).parents[2] / "tasks" / "pick_up_cup.toml")
        .read_text()
        .replace("max_keyframes", "max_keyframes = 9\n#", 1)
    )
    assert task_digest(edited) != good["task_digest"]
    for attrs in (
        good | {"task_digest": task_digest(edited)},
        {k: v for k, v in good.items() if k != "task_digest"},
    ):
        with pytest.raises(
            UsageError, match="collected from .*version of task 'pick_up_cup'.*collect the demos again"
        ):
            check_demo_file(attrs, 4, tmp_path / "d.h5", preset, job)
    older = {k: v for k, v in good.items() if k != "keyframe_rule"}  # collected before the rule
    with pytest.raises(UsageError, match="keyframes found by the rule None.*delete the file"):
        check_demo_file(older, 4, tmp_path / "d.h5", preset, job)
    for attrs, count, needle in [
        (good, 1, "holds 1 demos, but this run trains on 4"),
        (good | {"seed": 3}, 4, "seed = 3"),
        (good | {"image_size": 64}, 4, "image_size = 64"),
        (good | {"task": "close_box"}, 4, "task = 'close_box'"),
    ]:
        with pytest.raises(UsageError, match="delete the file") as error:
            check_demo_file(attrs, count, tmp_path / "d.h5", preset, job)
        assert needle in str(error.value)


def test_rollouts_get_as_many_keyframes_as_the_demos_reached():
    demos = [SimpleNamespace(is_keyframe=np.array([False, True] * n)) for n in (7, 9, 8)]
    assert keyframe_budget(demos) == 10  # the longest demo: 9 keyframes reached, then the last one
    assert with_keyframe_budget("put_rubbish_in_bin", 10).max_keyframes == 10  # the task file allows 7
    assert with_keyframe_budget("pick_up_cup", 4).max_keyframes == 6  # never lowered


def test_a_run_without_its_weights_writes_a_skipped_row_naming_the_missing_file(tmp_path):
    job = Job("close_box", "r3m", 0, 4)
    row = run_one(PRESETS["smoke"], job, tmp_path, weights_dir=tmp_path / "weights")
    assert row["status"] == "skipped" and str(tmp_path / "weights") in row["reason"]
    assert row["reason"].startswith("weights missing: ")
    written = json.loads(row_path(tmp_path, job).read_text())
    assert {k: written[k] for k in ("status", "reason", "method")} == {
        k: row[k] for k in ("status", "reason", "method")
    }
    assert row["config_hash"] == config_hash(PRESETS["smoke"].config, job)
    assert not (tmp_path / "demos").exists()  # nothing collected for a run that cannot train


def test_a_pending_run_crosses_to_a_worker_whole():
    pending = PendingRun(PRESETS["smoke"], Job("close_box", "state", 1, 4), Path("/tmp/run"), None, 2)
    assert pickle.loads(pickle.dumps(pending)) == pending


def test_demos_already_in_the_run_folder_are_not_collected_again(tmp_path):
    path = tmp_path / "demos" / "close_box.h5"
    path.parent.mkdir()
    path.write_bytes(b"kept")
    assert ensure_demos("close_box", PRESETS["smoke"], tmp_path) == path
    assert path.read_bytes() == b"kept" and list(path.parent.iterdir()) == [path]


def test_a_failure_is_one_line_naming_its_kind():
    assert _one_line(ValueError("first\nsecond")) == "ValueError: first"
    assert _one_line(RuntimeError("x" * 400)) == "RuntimeError: " + "x" * 300
    assert _one_line(KeyError()) == "KeyError"


def test_a_run_s_thread_count_reaches_torch_opencv_and_blas():
    before = torch.get_num_threads(), cv2.getNumThreads()
    try:
        for threads in (2, 1):
            use_threads(threads)
            assert (torch.get_num_threads(), cv2.getNumThreads()) == (threads, threads)
            assert all(pool["num_threads"] == threads for pool in threadpool_info())
    finally:
        torch.set_num_threads(before[0])
        cv2.setNumThreads(before[1])
        threadpool_limits(None)
