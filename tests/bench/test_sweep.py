"""The runner: rows the same however the runs are started, read back, redone when damaged,
resumed after a kill; Ray; the run folder's lock."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pocr_bench.bench.methods import get_method
from pocr_bench.errors import UsageError

from ..runs import curves_of, needs_a_private_ray_cluster, rows_of, run_smoke, smoke_command


def test_one_worker_gives_the_rows_of_two(smoke_run, tmp_path):
    out, result, _ = smoke_run
    assert result.returncode == 0, result.stderr
    methods = [
        "state",
        "pocr/gt-effnet/rnn",
        "effnet",
    ]  # the recurrent row differed between worker modes before threads were fixed
    single = run_smoke(tmp_path / "one", "--workers", "1", "--methods", *methods)
    assert single.returncode == 0, single.stderr
    two = {key: row for key, row in rows_of(out).items() if key[1] in methods}
    assert rows_of(tmp_path / "one") == two and len(two) == 3


def test_rollouts_side_by_side_give_the_rows_of_one_after_another(smoke_run, tmp_path):
    out, result, _ = smoke_run
    assert result.returncode == 0, result.stderr
    side = run_smoke(tmp_path / "side", "--methods", "state", "--set", "evaluation.parallel_episodes=2")
    assert side.returncode == 0, side.stderr
    [row] = [json.loads(p.read_text()) for p in (tmp_path / "side" / "rows").glob("*.json")]
    alone = json.loads((out / "rows" / "pick_up_cup__state__seed0__demos4.json").read_text())
    assert row["config_hash"] != alone["config_hash"]  # the setting is hashed
    # Everything the run measured is the same, to the bit (what differs: where, when and how it ran).
    made_here = {"config", "config_hash", "versions", "commit", "timings", "recordings"}
    assert {k: v for k, v in row.items() if k not in made_here} == {
        k: v for k, v in alone.items() if k not in made_here
    }
    assert len(row["final_rollouts"]) == len(row["novel_final_rollouts"]) == 2


PINNED_KERNELS = "torch AVX2, oneDNN AVX2, MKL AVX2"


def test_every_row_names_the_cpu_kernels_its_worker_computed_with(smoke_run):
    out, result, _ = smoke_run
    assert result.returncode == 0, result.stderr
    rows = [json.loads(p.read_text()) for p in (out / "rows").glob("*.json")]
    done = [row for row in rows if row["status"] == "done"]
    assert done and all(row["versions"]["cpu kernels"] == PINNED_KERNELS for row in done)


@pytest.mark.parametrize(
    "environment, expected",
    [
        ({}, "avx2 AVX2 AVX2 AVX2"),  # pinned by pocr-bench itself, before torch picks a kernel
        ({"POCR_CPU_ISA": "native"}, "None None None"),  # each library chooses
        ({"ONEDNN_MAX_CPU_ISA": "AVX512_CORE"}, "avx2 AVX512_CORE AVX2 AVX2"),  # a variable given is kept
    ],
)
def test_a_pocr_bench_process_pins_the_cpu_kernels_unless_told_not_to(environment, expected):
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("the pinned instruction set is x86's; elsewhere nothing is pinned")
    from pocr_bench.cpu import CHOICE, PINS

    env = {k: v for k, v in os.environ.items() if k not in (CHOICE, *PINS)} | environment
    code = (
        "import os, pocr_bench, torch; torch.ones(4) @ torch.ones(4); "
        "print(*(os.environ.get(k) for k in ('ATEN_CPU_CAPABILITY', 'ONEDNN_MAX_CPU_ISA', "
        "'MKL_ENABLE_INSTRUCTIONS')), torch.backends.cpu.get_cpu_capability() if "
        "os.environ.get('ATEN_CPU_CAPABILITY') else '')"
    )
    found = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert found.returncode == 0, found.stderr
    assert found.stdout.split() == expected.split()


def test_a_damaged_row_is_redone_with_a_warning(smoke_run, tmp_path):
    import shutil

    out, _, _ = smoke_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    damaged = copy / "rows" / "pick_up_cup__effnet__seed0__demos4.json"
    damaged.write_text('{"task": "pick_up')  # a write cut short
    (copy / "manifest.json").write_text("{")
    result = run_smoke(copy, "--workers", "1")
    assert result.returncode == 0, result.stderr
    assert f"{damaged} is damaged" in result.stderr and "manifest.json was damaged" in result.stderr
    assert rows_of(copy) == rows_of(out)
    assert len(json.loads((copy / "manifest.json").read_text())["invocations"]) == 1  # rebuilt
    assert list(copy.glob("manifest.json.damaged-*"))  # the damaged one set aside, not lost


def test_a_skipped_row_is_retried_once_its_weights_appear(tmp_path):
    from pocr_bench.bench.presets import PRESETS, Job
    from pocr_bench.bench.rows import config_hash, finished_row, row_path
    from pocr_bench.what import weights

    preset, method = PRESETS["smoke"], get_method("liv")
    job = Job("pick_up_cup", "liv", 0, preset.config.data.demos)
    path = row_path(tmp_path, job)
    path.parent.mkdir(parents=True)
    path.write_text(
        json.dumps(
            {"status": "skipped", "config_hash": config_hash(preset.config, job), "reason": "weights missing"}
        )
    )
    assert (
        finished_row(path, config_hash(preset.config, job), method, tmp_path / "weights")["status"]
        == "skipped"
    )
    for file in weights.paths("liv", tmp_path / "weights"):
        file.parent.mkdir(parents=True, exist_ok=True)
        file.write_bytes(b"now present")
    assert finished_row(path, config_hash(preset.config, job), method, tmp_path / "weights") is None


def test_an_optional_side_file_is_not_required(tmp_path):
    from pocr_bench.bench.rows import missing_weights
    from pocr_bench.what import weights

    entry = weights.get("liv")
    checkpoint = next(f for f in entry.files if f.checkpoint)
    path = weights.file_path(entry, checkpoint, tmp_path)
    assert (
        missing_weights(get_method("liv"), tmp_path)
        and "model.pt" in missing_weights(get_method("liv"), tmp_path)[0]
    )
    path.parent.mkdir(parents=True)
    path.write_bytes(b"x")
    assert (
        missing_weights(get_method("liv"), tmp_path) == []
    )  # config.yaml is published beside it, not needed


def test_a_reused_demo_file_must_match_the_configuration(tmp_path):
    from pocr_bench.bench.presets import PRESETS, Job
    from pocr_bench.bench.run import check_demo_file

    preset = PRESETS["smoke"]
    job = Job("pick_up_cup", "effnet", 0, 4)
    from pocr_bench.demos.keyframes import KEYFRAME_RULE
    from pocr_bench.task.spec import task_digest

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


def test_a_refused_demo_file_is_refused_before_anything_is_written(tmp_path):
    from pocr_bench.demos.dataset import collect

    out = tmp_path / "run"
    collect("pick_up_cup", 1, seed=5, out_dir=out / "demos", image_size=32, progress=False)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    result = run_smoke(out, "--methods", "state", "--tasks", "pick_up_cup")
    assert result.returncode == 2, result.stderr
    (line,) = [line for line in result.stderr.splitlines() if not line.startswith("pybullet build time")]
    assert "holds seed = 5, but this run needs 0" in line and "delete the file" in line
    assert not (out / "manifest.json").exists() and not (out / "rows").exists()
    assert sorted(p.relative_to(out) for p in out.rglob("*") if p.name != ".lock") == before


def test_smoke_run_end_to_end(smoke_run):
    out, result, seconds = smoke_run
    assert result.returncode == 0, result.stderr
    rows = {
        json.loads(p.read_text())["method"]: json.loads(p.read_text()) for p in (out / "rows").glob("*.json")
    }
    assert set(rows) == {
        "state",
        "pocr/gt-effnet",
        "effnet",
        "scratch",
        "vima/gt",
        "pocr/gt-effnet/rnn",
        "pocr/sam-liv",
    }
    assert all(rows[m]["status"] == "done" for m in rows if m != "pocr/sam-liv")
    from pocr_bench.bench.rows import ResultRow

    for row in rows.values():  # every key a run writes is in the rows' one schema
        assert set(row) <= set(ResultRow.__annotations__), set(row) - set(ResultRow.__annotations__)
    done = rows["pocr/gt-effnet"]
    assert done["status"] == "done" and [s for s, _ in done["curve"]] == [60, 120]
    assert 0 <= done["max_success"] <= 1 and done["max_success"] >= done["final_success"]
    assert "novel_max_success" in done and done["config_hash"] and done["commit"]
    skipped = rows["pocr/sam-liv"]
    assert (
        skipped["status"] == "skipped"
        and "weights missing" in skipped["reason"]
        and "model.pt" in skipped["reason"]
    )
    table = (out / "reports" / "results.md").read_text()
    assert "skipped — weights missing" in table and "pocr/gt-effnet" in table
    assert (out / "reports" / "results.csv").is_file() and (out / "manifest.json").is_file()


def test_a_finished_run_is_not_redone(smoke_run):
    out, _, _ = smoke_run
    rows = sorted((out / "rows").glob("*.json"))
    before = {p.name: (p.read_text(), p.stat().st_mtime_ns) for p in rows}
    result = run_smoke(out)
    assert result.returncode == 0, result.stderr
    # Same rows, not rewritten: a finished run is read back, never trained again.
    assert {
        p.name: (p.read_text(), p.stat().st_mtime_ns) for p in sorted((out / "rows").glob("*.json"))
    } == before


@pytest.mark.parametrize("rows_before_kill", [0, 1, 2])
def test_killed_run_resumes_to_the_same_rows(smoke_run, tmp_path, rows_before_kill):
    out, _, _ = smoke_run
    victim = tmp_path / "killed"
    methods = [
        "--methods",
        "pocr/gt-effnet",
        "effnet",
        "state",
        "pocr/sam-liv",
    ]  # trained slot, flat, state and skipped rows
    process = subprocess.Popen(
        smoke_command(victim, "--workers", "2", *methods),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    rows = victim / "rows"
    deadline = time.time() + 300
    # 0: during demo collection; 1, 2: with that many rows written
    ready = (
        (lambda: (victim / "demos").is_dir())
        if rows_before_kill == 0
        else (lambda: rows.is_dir() and len(list(rows.glob("*.json"))) >= rows_before_kill)
    )
    while time.time() < deadline and not ready() and process.poll() is None:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert len(list(rows.glob("*.json")) if rows.is_dir() else []) < 4
    result = run_smoke(victim, "--workers", "2", *methods)
    assert result.returncode == 0, result.stderr
    expected = {key: row for key, row in rows_of(out).items() if key[1] in methods[1:]}
    assert rows_of(victim) == expected and len(expected) == 4
    # Each trained run's curve once (a run redone after the kill starts its own afresh), as the
    # uninterrupted sweep wrote it.
    resumed_curves, whole_curves = curves_of(victim), curves_of(out)
    assert (
        resumed_curves == {name: whole_curves[name] for name in resumed_curves} and len(resumed_curves) == 3
    )
    # The killed invocation stays on record, unfinished; the one that resumed it says what it did.
    manifest = json.loads((victim / "manifest.json").read_text())
    killed, resumed = manifest["invocations"]
    assert killed["finished"] is None and killed["to_run"] == 4
    assert resumed["finished"] is not None and resumed["ran"] + resumed["read_back"] == 4
    walls = [wall for wall in (killed["sweep_s"], resumed["sweep_s"]) if wall is not None]
    assert manifest["sweep_s_summed_over_invocations"] == round(sum(walls), 1)


def test_ray_executor_gives_the_same_rows_as_local_workers(smoke_run, tmp_path):
    needs_a_private_ray_cluster()
    import pandas as pd

    out, _, _ = smoke_run
    methods = ["pocr/gt-effnet", "effnet"]
    result = run_smoke(tmp_path / "ray", "--executor", "ray", "--workers", "2", "--methods", *methods)
    assert result.returncode == 0, result.stderr
    compared = [
        "task",
        "method",
        "seed",
        "status",
        "max_success",
        "final_success",
        "novel_max_success",
        "config_hash",
    ]
    local = pd.read_csv(out / "reports" / "results.csv")
    local = local[local.method.isin(methods)].reset_index(drop=True)[compared]
    pd.testing.assert_frame_equal(local, pd.read_csv(tmp_path / "ray" / "reports" / "results.csv")[compared])
    assert (
        json.loads((tmp_path / "ray" / "manifest.json").read_text())["invocations"][-1]["executor"] == "ray"
    )
    for row in (tmp_path / "ray" / "rows").glob("*.json"):  # the kernels' pin reached Ray's workers
        assert json.loads(row.read_text())["versions"]["cpu kernels"] == PINNED_KERNELS


def test_smoke_rows_attribute_failures_and_record_rollouts(smoke_run, tmp_path):
    out, _, _ = smoke_run
    from pocr_bench.learn.attribution import KINDS

    rows = {
        json.loads(p.read_text())["method"]: json.loads(p.read_text()) for p in (out / "rows").glob("*.json")
    }
    for method in ("pocr/gt-effnet", "vima/gt"):
        counts = rows[method]["attribution"]
        failures = round(
            (1 - rows[method]["final_success"]) * rows[method]["config"]["evaluation"]["final_episodes"]
        )
        assert set(counts) == set(KINDS) and sum(counts.values()) == failures
    assert "attribution" not in rows["effnet"]  # a flat feature has no slots to blame
    assert "## Why the slot policies failed" in (out / "reports" / "results.md").read_text()
    result = run_smoke(tmp_path / "rec", "--methods", "pocr/gt-effnet", "--rerun-episodes", "1")
    assert result.returncode == 0, result.stderr
    recorded = sorted((tmp_path / "rec" / "rerun").rglob("*.rrd"))
    assert [p.name for p in recorded] == [
        "pick_up_cup-seed1000000.rrd",
        "pick_up_cup_novel_distractors-seed1000000.rrd",
    ]
    from rerun.chunk import RrdReader

    entities = {str(chunk.entity_path).lstrip("/") for chunk in RrdReader(recorded[0]).stream().to_chunks()}
    assert {
        "camera/rgb",
        "camera/gt_seg",
        "slots/0/mask",
        "policy/action",
        "policy/expert_action",
        "robot/ee",
    } <= entities


def test_rollouts_get_as_many_keyframes_as_the_demos_reached():
    from types import SimpleNamespace

    from pocr_bench.bench.run import keyframe_budget, with_keyframe_budget

    demos = [SimpleNamespace(is_keyframe=np.array([False, True] * n)) for n in (7, 9, 8)]
    assert keyframe_budget(demos) == 10  # the longest demo: 9 keyframes reached, then the last one
    assert with_keyframe_budget("put_rubbish_in_bin", 10).max_keyframes == 10  # the task file allows 7
    assert with_keyframe_budget("pick_up_cup", 4).max_keyframes == 6  # never lowered


def test_report_only_writes_the_tables_of_the_finished_runs(smoke_run, tmp_path):
    import shutil

    out, _, _ = smoke_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    before = sorted(p.name for p in (copy / "rows").glob("*.json"))
    result = run_smoke(
        copy, "--methods", "state", "effnet", "pocr/gt-none", "--report-only"
    )  # gt-none never ran
    assert result.returncode == 0, result.stderr
    assert "1 of 3 runs are not finished" in result.stderr
    assert sorted(p.name for p in (copy / "rows").glob("*.json")) == before  # nothing ran
    table = (copy / "reports" / "results.md").read_text()
    assert "| state " in table and "| effnet " in table and "pocr/gt-none" not in table
    empty = run_smoke(tmp_path / "empty", "--report-only")
    assert empty.returncode == 2 and "holds no finished rows" in empty.stderr
    # The same runs under another setting, compared claim by claim beside this run's.
    variant = tmp_path / "variant"
    (variant / "rows").mkdir(parents=True)
    for path in (copy / "rows").glob("*effnet*.json"):
        row = json.loads(path.read_text())
        row["config"]["what"]["pca_dims"] = 16
        (variant / "rows" / path.name).write_text(json.dumps(row))
    compared = run_smoke(copy, "--report-only", "--sensitivity", str(variant))
    assert compared.returncode == 0, compared.stderr
    assert "what.pca_dims = 16 (4 in this run)" in (copy / "reports" / "claims.md").read_text()
    bad = run_smoke(copy, "--report-only", "--sensitivity", str(tmp_path / "empty"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no result rows in" in bad.stderr


def test_a_second_run_on_a_folder_in_use_is_refused_naming_the_first(tmp_path):
    from pocr_bench.bench.sweep import hold_run_folder

    out = tmp_path / "out"
    with hold_run_folder(out):
        second = run_smoke(out, "--methods", "state")
        assert second.returncode == 2 and second.stderr.count("\n") == 1
        assert f"another run (pid {os.getpid()}) is working in {out}" in second.stderr
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # the refused run wrote nothing
        # Reading the tables of a run under way is not working in it.
        report = run_smoke(out, "--methods", "state", "--report-only")
        assert "another run" not in report.stderr and "holds no finished rows" in report.stderr
    with hold_run_folder(out):  # released when its holder is done with it
        pass
    # Bad input is refused before the folder is touched.
    fresh = tmp_path / "fresh"
    refused = run_smoke(fresh, "--methods", "nonsense")
    assert refused.returncode == 2 and not fresh.exists()


def _committed_row(**changes) -> dict:
    """The committed default run's first row, with ``changes``."""
    from pathlib import Path

    rows = json.loads((Path(__file__).parents[2] / "reports" / "default" / "rows.json").read_text())
    return next(row for row in rows if row["status"] == "done") | changes


def test_rows_from_a_file_of_malformed_rows_is_one_line(tmp_path):
    for name, text, needle in (
        ("not-rows.json", json.dumps([1, "x"]), "row 0 is not a JSON object"),
        (
            "stripped.json",
            json.dumps([{"task": "close_box", "method": "state", "seed": 0, "demos": 4, "status": "done"}]),
            "row 0 lacks",
        ),
        ("deep.json", "[" * 100_000, "nested too deeply"),
        ("/dev/zero", None, "not a regular file"),
        ("lots.json", json.dumps([_committed_row(final_success="lots")]), "row 0 has a final_success"),
    ):
        path = tmp_path / name if text is not None else name
        if text is not None:
            path.write_text(text)
        result = run_smoke(
            tmp_path / "run", "--methods", "state", "--tasks", "close_box", "--rows-from", str(path)
        )
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr, (
            result.stderr
        )
    assert not (tmp_path / "run" / "rows").exists()


@pytest.mark.parametrize(
    "changes,problem",
    [
        ({}, None),
        ({"final_success": "lots"}, "has a final_success that is not the share"),
        ({"final_success": 0.5}, "has a final_success that is not the share"),
        ({"final_rollouts": [1] * 100}, "holds 100 final rollouts where its configuration has 20"),
        ({"final_rollouts": [2] * 20}, "final_rollouts that are not a list of 0s and 1s"),
        ({"seed": "0"}, "has a seed that is not a whole number"),
        ({"method": ["state"]}, "has a method that is not text"),
        ({"curve": [[1500, 7]]}, "has a curve that is not a list of [step, success rate] pairs"),
        ({"curve": "up"}, "has a curve that is not"),
        ({"max_success": -1}, "has a max_success that is not a rate"),
        ({"status": "hacked"}, "has status 'hacked', not one of done, skipped, failed"),
        (
            {"config": ["not", "a", "table"], "final_rollouts": [1]},
            "has a final_success that is not the share",
        ),
        ({"novel_final_rollouts": [1, 0], "novel_final_success": 0.5}, "holds 2 novel_final rollouts"),
    ],
)
def test_a_row_from_elsewhere_is_checked_field_by_field(changes, problem):
    from pocr_bench.bench.rows import row_problem

    found = row_problem(_committed_row(**changes))
    assert found == problem if problem is None else problem in found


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
    from pocr_bench.bench.explain import _previous, explanation_problem

    row = _committed_row()
    failure = {"seed": 1, "label": "policy_error", "fixed_by": ["expert_keyframe"], "replays": []}
    explanation = {"task": row["task"], "method": row["method"], "config_hash": row["config_hash"]}
    explanation |= {"failures": [failure]} | changes
    found = explanation_problem(explanation, row)
    assert found == problem if problem is None else problem in found
    path = tmp_path / "explanation.json"
    path.write_text(json.dumps(explanation))
    assert (_previous(path, row) is None) == (problem is not None)  # a damaged one is left out
    assert (problem is None) == ("damaged" not in capsys.readouterr().err)


def test_json_from_elsewhere_is_read_only_from_a_regular_file_of_bounded_size(tmp_path):
    import os

    from pocr_bench.io import read_json

    fifo = tmp_path / "x.json"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="not a regular file"):
        read_json(fifo)  # opening a FIFO would wait for a writer forever
    big = tmp_path / "big.json"
    big.write_text(json.dumps(list(range(1000))))
    with pytest.raises(ValueError, match="larger than 100 bytes"):
        read_json(big, limit=100)
    assert read_json(big) == list(range(1000))
    with pytest.raises(FileNotFoundError):
        read_json(tmp_path / "missing.json")


def test_a_stopped_sweep_keeps_the_wall_time_of_the_runs_it_finished(tmp_path, monkeypatch):
    from pocr_bench.bench import sweep
    from pocr_bench.bench.presets import resolve_preset

    preset = resolve_preset("smoke", methods=["state", "effnet", "scratch"])
    finished = []
    collecting_s = 0.3

    def two_then_stopped(pending, *args):
        for run in pending[:2]:
            finished.append(run.job)
            yield {"task": run.job.task, "method": run.job.method, "seed": run.job.seed, "status": "done"}
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "execute", two_then_stopped)
    monkeypatch.setattr(sweep, "ensure_demos", lambda *args: time.sleep(collecting_s))
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(preset, tmp_path, progress=False)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    (stopped,) = manifest["invocations"]
    assert stopped["finished"] is None and stopped["to_run"] == 3 and stopped["ran"] == 2 == len(finished)
    # The wall time counts demo collection too: a study from nothing spends minutes there.
    tasks = len(preset.tasks)
    assert stopped["sweep_s"] >= stopped["demos_s"] >= round(collecting_s * tasks, 1)
    assert manifest["sweep_s_summed_over_invocations"] == stopped["sweep_s"]


def test_a_row_made_with_other_weights_is_not_read_back(tmp_path):
    import torch

    from pocr_bench.what import weights

    from ..checkpoints import save_official

    first, second = tmp_path / "A", tmp_path / "B"
    save_official("r3m", first)
    checkpoint = torch.load(weights.checkpoint_path("r3m", first), weights_only=True)
    checkpoint["r3m"]["module.convnet.conv1.weight"] *= 1.5
    weights.checkpoint_path("r3m", second).parent.mkdir(parents=True)
    torch.save(checkpoint, weights.checkpoint_path("r3m", second))
    out, only_r3m = tmp_path / "run", ["--methods", "r3m", "--workers", "1"]
    made = run_smoke(out, *only_r3m, "--weights-dir", str(first))
    assert made.returncode == 0, made.stderr
    (path,) = (out / "rows").glob("*.json")
    row_a = json.loads(path.read_text())
    again = run_smoke(out, *only_r3m, "--weights-dir", str(first))
    assert again.returncode == 0 and "redone" not in again.stderr
    assert json.loads(path.read_text()) == row_a
    other = run_smoke(out, *only_r3m, "--weights-dir", str(second))
    assert other.returncode == 0, other.stderr
    assert "was made with another r3m checkpoint r3m_50/model.pt" in other.stderr
    row_b = json.loads(path.read_text())
    assert row_b["checkpoints"]["r3m"] != row_a["checkpoints"]["r3m"]
    # Trained on B's encodings: not A's, read from a cache whose key named no checkpoint.
    assert row_b["final_loss"] != row_a["final_loss"]


def _is_worker(pid: str) -> bool:
    """A runner's child that is one of its workers (a fork of it), not a git it started."""
    try:
        return b"pocr_bench.cli" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:  # gone already
        return False


def test_a_worker_killed_for_memory_takes_only_its_own_run(smoke_run, tmp_path):
    out, _, _ = smoke_run
    victim = tmp_path / "killed"
    methods = ["--methods", "state", "effnet", "pocr/gt-effnet", "pocr/gt-effnet/rnn"]
    process = subprocess.Popen(
        smoke_command(victim, "--workers", "2", *methods),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    children = Path(f"/proc/{process.pid}/task/{process.pid}/children")
    deadline, killed = time.time() + 300, None
    while time.time() < deadline and killed is None and process.poll() is None:
        workers = [
            pid for pid in (children.read_text().split() if children.exists() else []) if _is_worker(pid)
        ]
        if workers:
            time.sleep(1.0)  # into its run
            killed = int(workers[0])
            os.kill(killed, signal.SIGKILL)  # as the kernel's out-of-memory killer does
        time.sleep(0.05)
    _, stderr = process.communicate(timeout=600)
    assert killed is not None and process.returncode == 1, stderr
    (line,) = [line for line in stderr.splitlines() if line.startswith("pocr-bench: error:")]
    assert "1 run(s) lost with their workers (the worker of pick_up_cup" in line
    assert "was killed by SIGKILL, most likely by the kernel for want of memory" in line
    assert "run the sweep again to redo them" in line and "Traceback" not in stderr
    # The runs beside it went on and finished; a restart redoes the lost one alone.
    assert len(list((victim / "rows").glob("*.json"))) == 3
    again = run_smoke(victim, "--workers", "2", *methods)
    assert again.returncode == 0, again.stderr
    expected = {key: row for key, row in rows_of(out).items() if key[1] in methods[1:]}
    assert rows_of(victim) == expected and len(expected) == 4


def test_a_sweep_removes_the_staging_files_of_dead_writers_only(tmp_path):
    from pocr_bench.io import remove_stale_staging_under

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    gone, live = int(dead.stdout), os.getpid()
    (tmp_path / "rows").mkdir()
    litter = [tmp_path / "rows" / f".a.json.tmp-{gone}", tmp_path / f".cache.npz.tmp-{gone}.npz"]
    (tmp_path / f".OUT.tmp-{gone}").mkdir()
    (tmp_path / f".OUT.tmp-{gone}" / f".inner.tmp-{gone}").write_text("")
    kept = [tmp_path / "rows" / f".b.json.tmp-{live}", tmp_path / ".x.tmp-notapid", tmp_path / "a.json"]
    for path in litter + kept:
        path.write_text("")
    removed = remove_stale_staging_under(tmp_path)
    assert set(removed) == {*litter, tmp_path / f".OUT.tmp-{gone}"}
    assert all(path.exists() for path in kept) and not any(path.exists() for path in litter)
