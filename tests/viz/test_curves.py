"""Training curves in TensorBoard: what a sweep's runs write, read back with TensorBoard's reader."""

from __future__ import annotations

import json

import pytest

from pocr_bench.viz.curves import LOSS_TAG, TrainingCurves, curves_dir, success_tag

from ..runs import curves_of


def test_every_trained_run_writes_its_loss_and_evaluations(smoke_run):
    out, result, _ = smoke_run
    assert result.returncode == 0, result.stderr
    rows = [json.loads(p.read_text()) for p in sorted((out / "rows").glob("*.json"))]
    curves = curves_of(out)
    done = {
        p.stem: row for p, row in zip(sorted((out / "rows").glob("*.json")), rows) if row["status"] == "done"
    }
    assert set(curves) == set(done) and len(done) >= 5  # a skipped run (no weights) trains nothing
    for name, row in done.items():
        curve = curves[name]
        assert curve["files"] == 1
        steps = row["config"]["train"]["steps"]
        assert [step for step, _ in curve[LOSS_TAG]] == list(range(50, steps + 1, 50))
        assert all(value > 0 for _, value in curve[LOSS_TAG])
        # The evaluations are the row's curve, step for step, on the task and on its variant.
        points, novel = curve[success_tag(row["task"])], curve[success_tag(row["novel_task"])]
        assert (
            [step for step, _ in points] == [step for step, _ in row["curve"]] == [step for step, _ in novel]
        )
        assert [value for _, value in points] == pytest.approx([value for _, value in row["curve"]])
        assert [value for _, value in novel] == pytest.approx(row["novel_curve"])


def test_a_run_started_again_starts_its_curve_afresh(tmp_path):
    folder = curves_dir(tmp_path, "pick_up_cup__state__seed0__demos4")
    first = TrainingCurves(folder, "the first attempt")
    first.loss(50, 1.0)
    first.close()
    (folder / "stale.txt").write_text("left by a stopped attempt")
    again = TrainingCurves(folder, "the second attempt")
    again.loss(50, 2.0)
    again.close()
    curve = curves_of(tmp_path)["pick_up_cup__state__seed0__demos4"]
    assert curve == {"files": 1, LOSS_TAG: [(50, 2.0)]}
    assert not (folder / "stale.txt").exists()
