"""The runner: rows the same however the runs are started, read back, redone when damaged,
resumed after a kill; Ray; the run folder's lock; bf16 refused before a sweep starts where it
measures far from fp32."""

import json
import os
import shutil
import signal
import subprocess
import time

import pandas as pd
import pytest
import torch
from rerun.chunk import RrdReader

from pocr_bench.bench import sweep
from pocr_bench.bench.methods import get_method
from pocr_bench.bench.presets import PRESETS, Job, resolve_preset
from pocr_bench.bench.rows import ResultRow, config_hash, finished_row, row_path
from pocr_bench.bench.sweep import _check_numerics, hold_run_folder
from pocr_bench.demos.dataset import collect
from pocr_bench.errors import UsageError
from pocr_bench.learn.attribution import KINDS
from pocr_bench.what import encoder as base
from pocr_bench.what import weights

from ..checkpoints import save_official
from ..runs import committed_row, curves_of, needs_a_private_ray_cluster, rows_of, run_smoke, smoke_command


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


PINNED_KERNELS = "torch AVX2, oneDNN AVX2, MKL AVX2, numpy X86_V3, OpenBLAS Haswell"


def test_every_row_names_the_cpu_kernels_its_worker_computed_with(smoke_run):
    out, result, _ = smoke_run
    assert result.returncode == 0, result.stderr
    rows = [json.loads(p.read_text()) for p in (out / "rows").glob("*.json")]
    done = [row for row in rows if row["status"] == "done"]
    assert done and all(row["versions"]["cpu kernels"] == PINNED_KERNELS for row in done)


def test_a_damaged_row_is_redone_with_a_warning(smoke_run, tmp_path):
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


def test_a_refused_demo_file_is_refused_before_anything_is_written(tmp_path):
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


# A kill after two rows is the costliest case and adds least to the first two: it runs with the slow tests.
@pytest.mark.parametrize("rows_before_kill", [0, 1, pytest.param(2, marks=pytest.mark.slow)])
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

    entities = {str(chunk.entity_path).lstrip("/") for chunk in RrdReader(recorded[0]).stream().to_chunks()}
    assert {
        "camera/rgb",
        "camera/gt_seg",
        "slots/0/mask",
        "policy/action",
        "policy/expert_action",
        "robot/ee",
    } <= entities


def test_report_only_writes_the_tables_of_the_finished_runs(smoke_run, tmp_path):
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
        ("lots.json", json.dumps([committed_row(final_success="lots")]), "row 0 has a final_success"),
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


def test_a_stopped_sweep_keeps_the_wall_time_of_the_runs_it_finished(tmp_path, monkeypatch):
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


@pytest.mark.slow  # a second sweep of its own (about 110 s of the suite)
def test_a_row_made_with_other_weights_is_not_read_back(tmp_path):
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


def test_a_sweep_refuses_bf16_before_it_starts_where_it_measures_far_from_fp32(monkeypatch, fresh_effnets):
    config = resolve_preset("default", overrides=["what.precision=bf16"]).config
    monkeypatch.setattr(base.Encoder, "bf16_agreement", lambda self, images: 0.99)
    with pytest.raises(UsageError, match="only 0.9900 to fp32"):
        _check_numerics(config)
    monkeypatch.setattr(base.Encoder, "bf16_agreement", lambda self, images: 0.9999)
    _check_numerics(config)  # accepted: nothing raised
