"""Explaining a run's failures: which rows can be explained, explanations read back (those from
elsewhere checked first), and the table and sentences of what would have fixed the failures."""

import json
import subprocess
from types import SimpleNamespace

import pytest
from scipy.stats import binomtest

from pocr_bench.bench.explain import (
    ALL_TASKS,
    FIXES,
    _previous,
    cell_table,
    explain,
    explanation_path,
    explanation_problem,
    finished_rows,
    markdown,
    method_totals,
    read_explanations,
    recording_paths,
    sentence,
    swaps_of,
    write_explain_reports,
)
from pocr_bench.bench.presets import jobs_of, resolve_preset
from pocr_bench.bench.rows import config_hash, row_path
from pocr_bench.errors import UsageError
from pocr_bench.learn.replay import SWAPS

from ..runs import cli_command, committed_row, run_smoke


@pytest.mark.parametrize(
    "changes,problem",
    [
        ({}, None),
        ({"failures": [1]}, "holds a failure that is not one explain writes"),
        ({"failures": [{"seed": 1, "label": "x", "fixed_by": [], "replays": []}]}, "holds a failure"),
        ({"failures": [{"seed": 1, "label": None, "fixed_by": ["magic"], "replays": []}]}, "holds a failure"),
        ({"task": None}, "names task None, not its row's"),
        ({"failures": None}, "has no list of failures"),
    ],
)
def test_an_explanation_from_elsewhere_is_checked_before_its_tables_read_it(
    tmp_path, capsys, changes, problem
):
    row = committed_row()
    failure = {"seed": 1, "label": "policy_error", "fixed_by": ["expert_keyframe"], "replays": []}
    explanation = {"task": row["task"], "method": row["method"], "config_hash": row["config_hash"]}
    explanation |= {"failures": [failure]} | changes
    found = explanation_problem(explanation, row)
    assert found == problem if problem is None else problem in found
    path = tmp_path / "explanation.json"
    path.write_text(json.dumps(explanation))
    assert (_previous(path, row) is None) == (problem is not None)  # a damaged one is left out
    assert (problem is None) == ("damaged" not in capsys.readouterr().err)


def test_explain_refuses_a_folder_without_rows_and_a_row_of_other_code(tmp_path):
    def explain(out):
        command = cli_command("explain", "--out", str(out), "--preset", "smoke")
        return subprocess.run(command + ["--methods", "state"], capture_output=True, text=True, timeout=120)

    empty = explain(tmp_path / "nothing")
    assert empty.returncode == 2 and empty.stderr.count("\n") == 1 and "no result rows" in empty.stderr
    job = jobs_of(resolve_preset("smoke", methods=["state"]))[0]
    path = row_path(tmp_path / "run", job)
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"status": "done", "config_hash": "0123456789abcdef"}))
    other = explain(tmp_path / "run")
    assert other.returncode == 2 and other.stderr.count("\n") == 1, other.stderr
    assert "was made by other code or settings" in other.stderr
    path.write_text('{"status": "do')  # a write cut short
    damaged = explain(tmp_path / "run")
    assert damaged.returncode == 2 and damaged.stderr.count("\n") == 1 and "cannot be read" in damaged.stderr
    assert not (tmp_path / "run" / "explain").exists()


@pytest.mark.slow
def test_explain_replays_a_finished_run_records_its_failures_and_resumes(tmp_path):
    """A smoke run's slot rows explained end to end: the report, a replay recording per failure
    asked for, and a second invocation that reads everything back instead of training again."""
    out = tmp_path / "run"
    ran = run_smoke(out, "--methods", "pocr/gt-effnet", "state")
    assert ran.returncode == 0, ran.stderr
    command = cli_command("explain", "--out", str(out), "--preset", "smoke")
    command += ["--methods", "pocr/gt-effnet", "state", "--rerun-episodes", "1", "--no-progress"]
    nothing_yet = subprocess.run(command + ["--report-only"], capture_output=True, text=True, timeout=300)
    assert nothing_yet.returncode == 2 and nothing_yet.stderr.count("\n") == 1, nothing_yet.stderr
    assert "no explanations of these runs yet" in nothing_yet.stderr
    first = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr
    report = json.loads((out / "reports" / "explain.json").read_text())
    runs = {run["method"]: run for run in report["runs"]}
    assert runs["state"]["swaps"] == ["expert_keyframe"] and "no slots" in runs["state"]["note"]
    assert runs["pocr/gt-effnet"]["swaps"] == ["gt_masks", "gt_binding", "expert_keyframe"]
    for run in runs.values():
        assert len(run["failures"]) == round((1 - run["final_success"]) * 2)  # the smoke's 2 final rollouts
    recorded = sorted((out / "rerun" / "explain").rglob("*.rrd"))
    assert len(recorded) == sum(min(len(run["failures"]), 1) for run in runs.values())
    written = {path: path.stat().st_mtime_ns for path in recorded}
    assert "explain: 2 run(s) replayed, 0 read back" in first.stderr
    again = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "reports" / "explain.json").read_text())["runs"] == report["runs"]
    assert {path: path.stat().st_mtime_ns for path in recorded} == written
    assert "explain: 0 run(s) replayed, 2 read back, 0 replay recording(s) written" in again.stderr
    tables = subprocess.run(command + ["--report-only"], capture_output=True, text=True, timeout=300)
    assert (
        tables.returncode == 0
        and json.loads((out / "reports" / "explain.json").read_text())["runs"] == report["runs"]
    )


def _failure(seed, fixed_by, label=None):
    return {"seed": seed, "label": label, "label_step": None, "replays": [], "fixed_by": fixed_by}


def _explained(task, method, failures, seed=0):
    return {"task": task, "method": method, "seed": seed, "config_hash": "0" * 16, "failures": failures}


EXPLAINED = [
    _explained(
        "pick_up_cup", "pocr/gt-effnet", [_failure(1, ["gt_masks"], "segmentation_miss"), _failure(2, [])]
    ),
    _explained(
        "pick_up_cup", "pocr/gt-effnet", [_failure(3, ["gt_masks", "gt_binding"], "binding_error")], 1
    ),
    _explained("close_box", "state", []),
]


def test_the_cell_table_counts_each_fix_over_a_cell_s_seeds_with_intervals_spanning_wilson_s():
    empty, cell = cell_table(EXPLAINED)
    assert (empty["task"], empty["failures"], cell["task"], cell["failures"]) == (
        "close_box",
        0,
        "pick_up_cup",
        3,
    )
    assert empty["none"] == {"count": 0, "share": None, "ci95": None, "ci95_wilson": None, "ci95_seeds": None}
    counts = {"gt_masks": 2, "gt_binding": 1, "expert_keyframe": 0, "none": 1, "more_than_one": 1}
    assert {fix: cell[fix]["count"] for fix in FIXES} == counts
    for fix, count in counts.items():
        wilson = binomtest(count, 3).proportion_ci(method="wilson")
        share = cell[fix]
        assert share["share"] == count / 3
        assert share["ci95_wilson"] == pytest.approx([wilson.low, wilson.high], abs=1e-4), fix
        (low, high), (seeds_low, seeds_high) = share["ci95"], share["ci95_seeds"]
        hull = [min(wilson.low, seeds_low), max(wilson.high, seeds_high)]
        assert [low, high] == pytest.approx(hull, abs=1e-4), fix
    assert cell["segmentation_miss_fixed_by_gt_masks"] == {"count": 1, "of": 1}
    assert cell["binding_error_fixed_by_gt_binding"] == {"count": 1, "of": 1}


def _runs_fixing(task, hits_per_seed):
    """One run per seed, its failures fixed by GT masks where ``hits_per_seed`` says so."""
    return [
        _explained(
            task,
            "pocr/gt-effnet",
            [_failure(i, ["gt_masks"] if hit else []) for i, hit in enumerate(hits)],
            s,
        )
        for s, hits in enumerate(hits_per_seed)
    ]


def test_a_share_s_interval_widens_with_the_seeds_spread_not_with_their_agreement():
    # Two seeds that disagree: one fixes all its ten failures, the other none.
    apart = cell_table(_runs_fixing("pick_up_cup", [[True] * 10, [False] * 10]))[0]["gt_masks"]
    # Three that agree, five of ten each: the seeds add nothing to the failures' own spread.
    alike = cell_table(_runs_fixing("pick_up_cup", [[True] * 5 + [False] * 5] * 3))[0]["gt_masks"]
    assert apart["share"] == alike["share"] == 0.5
    wilson_low, wilson_high = apart["ci95_wilson"]
    assert wilson_low > 0.25 and wilson_high < 0.75
    # Resampled, both seeds come out alike in a quarter of draws each way: 0 and 1 are in reach.
    assert apart["ci95_seeds"] == [0.0, 1.0] and apart["ci95"] == [0.0, 1.0]
    assert alike["ci95_seeds"] == pytest.approx(alike["ci95_wilson"], abs=0.05)
    assert alike == cell_table(_runs_fixing("pick_up_cup", [[True] * 5 + [False] * 5] * 3))[0]["gt_masks"]
    # A share of 0 resamples to 0 alone: Wilson's interval keeps the width the failures allow.
    never = cell_table(_runs_fixing("pick_up_cup", [[False] * 10] * 3))[0]["gt_masks"]
    assert never["ci95_seeds"] == [0.0, 0.0] and never["ci95"] == never["ci95_wilson"]
    assert never["ci95"][1] > 0.08


def test_a_method_s_totals_count_each_failure_of_all_its_tasks_once():
    runs = [*EXPLAINED, _explained("close_box", "pocr/gt-effnet", [_failure(4, ["expert_keyframe"])])]
    totals = {entry["method"]: entry for entry in method_totals(runs)}
    assert set(totals) == {"pocr/gt-effnet", "state"}
    gt = totals["pocr/gt-effnet"]
    assert (gt["task"], gt["failures"]) == (ALL_TASKS, 4)
    counts = {"gt_masks": 2, "gt_binding": 1, "expert_keyframe": 1, "none": 1, "more_than_one": 1}
    assert {fix: gt[fix]["count"] for fix in FIXES} == counts
    wilson = binomtest(2, 4).proportion_ci(method="wilson")
    assert gt["gt_masks"]["ci95_wilson"] == pytest.approx([wilson.low, wilson.high], abs=1e-4)
    # the per-task cells hold the same failures, split by task
    cells = [c for c in cell_table(runs) if c["method"] == "pocr/gt-effnet"]
    assert sum(c["failures"] for c in cells) == gt["failures"]
    assert sum(c["gt_masks"]["count"] for c in cells) == gt["gt_masks"]["count"]
    assert totals["state"]["failures"] == 0 and totals["state"]["none"]["ci95"] is None


def test_the_table_and_sentences_say_what_would_have_fixed_the_failures(tmp_path):
    table = cell_table(EXPLAINED)
    lines = markdown(table).splitlines()
    assert lines[2].startswith("| close_box | state | 0 | - | - | - | - | - |")
    assert lines[3].startswith(
        "| pick_up_cup | pocr/gt-effnet | 3 | 67 % [21, 100] | 33 % [0, 100] | 0 % [0, 56] |"
    )
    assert lines[3].endswith("| 1 of 1 | 1 of 1 |")
    assert sentence(table[0], 1) == "`close_box`, `state`: no failure to explain (1 seed(s))."
    assert sentence(table[1], 2).startswith(
        "`pick_up_cup`, `pocr/gt-effnet` (3 failed rollouts, 2 seed(s)): GT masks would have fixed 67 % [21, 100]"
    )
    paths = write_explain_reports(EXPLAINED, tmp_path)
    totals = method_totals(EXPLAINED)
    assert json.loads(paths["json"].read_text()) == {"cells": table, "methods": totals, "runs": EXPLAINED}
    assert paths["markdown"].read_text().endswith(markdown(table + totals))
    assert "resamples the training seeds within each task" in paths["markdown"].read_text()
    assert "| all tasks | pocr/gt-effnet | 3 |" in paths["markdown"].read_text()


def test_only_methods_with_slots_have_masks_and_a_binding_to_swap():
    def observer(has_slots):
        return SimpleNamespace(method=SimpleNamespace(kind=SimpleNamespace(has_slots=has_slots)))

    assert swaps_of(observer(True)) == SWAPS
    assert swaps_of(observer(False)) == ("expert_keyframe",)


def test_finished_rows_of_this_code_are_explained_and_their_explanations_read_back(tmp_path, capsys):
    preset = resolve_preset("smoke", methods=["state"], tasks=["close_box"])
    job = jobs_of(preset)[0]
    with pytest.raises(UsageError, match="holds no finished rows of this preset"):
        finished_rows(preset, tmp_path)
    path = row_path(tmp_path, job)
    path.parent.mkdir()
    path.write_text(json.dumps(committed_row(status="skipped")))
    with pytest.raises(UsageError, match="holds no finished rows"):
        finished_rows(preset, tmp_path)  # a skipped row has nothing to explain
    mine = committed_row(task=job.task, method=job.method, seed=job.seed, demos=job.demos)
    mine["config_hash"] = config_hash(preset.config, job)
    path.write_text(json.dumps(mine))
    assert finished_rows(preset, tmp_path) == [(job, mine)]
    with pytest.raises(UsageError, match="holds no explanations of these runs yet"):
        explain(preset, tmp_path, report_only=True)
    explanation = _explained(job.task, job.method, [_failure(1000000, ["expert_keyframe"])], job.seed)
    explanation["config_hash"] = mine["config_hash"]
    explanation_path(tmp_path, job).parent.mkdir()
    explanation_path(tmp_path, job).write_text(json.dumps(explanation))
    assert explain(preset, tmp_path, report_only=True) == [explanation]
    assert read_explanations(tmp_path, [mine]) == [explanation]
    # An explanation of another configuration's row is not this row's: left out, silently.
    assert read_explanations(tmp_path, [mine | {"config_hash": "f" * 16}]) == []
    assert capsys.readouterr().err == ""
    (recording,) = recording_paths(tmp_path, job, explanation, 3)
    assert recording == tmp_path / "rerun" / "explain" / path.stem / "close_box-seed1000000.rrd"
