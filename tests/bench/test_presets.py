"""The presets: narrowing and overrides, and the committed reports' rows as this code's presets make them."""

import json
from pathlib import Path

import pytest

from pocr_bench.bench.explain import read_explanations, seed_explanations
from pocr_bench.bench.methods import get_method
from pocr_bench.bench.presets import PRESETS, Job, jobs_of, preset_key, resolve_preset
from pocr_bench.bench.rows import config_hash, finished_row, manifest_of, row_path, seed_rows
from pocr_bench.errors import UsageError

# The task files each committed report was made on (the earlier tasks' study keeps its own,
# reports/earlier/study/tasks, and was made by an earlier preset).
REPORT_TASKS = {
    "study": "tasks",
    "default": "tasks",
    "supplement/bc-rnn": "tasks",
    "supplement/demos": "tasks",
}


def test_resolve_preset_applies_overrides_and_narrows():
    preset = resolve_preset("default", tasks=["close_box"], methods=["state"], overrides=["train.steps=10"])
    assert preset.tasks == ("close_box",) and preset.methods == ("state",) and preset.config.train.steps == 10
    assert preset.demo_tasks == () and [j.demos for j in jobs_of(preset)] == [
        preset.config.data.demos
    ]  # no demo-count jobs
    with pytest.raises(UsageError, match="unknown preset"):
        resolve_preset("huge")


def test_the_demo_count_ablation_narrows_to_some_counts_as_an_invocation_of_its_sweep():
    whole = PRESETS["supplement"]
    ends = resolve_preset("supplement", demo_counts=[10])
    assert {j.demos for j in jobs_of(ends)} == {10, whole.config.data.demos}
    # Every main-count run stays (the other end of each gain), and only the 10-demo ablation runs.
    assert set(jobs_of(ends)) == {j for j in jobs_of(whole) if j.demos in (10, whole.config.data.demos)}
    assert preset_key(ends) == preset_key(whole)  # its wall time counts for the supplement
    assert jobs_of(resolve_preset("supplement", demo_counts=[10, 25, 50])) == jobs_of(whole)
    with pytest.raises(UsageError, match="--demo-counts 30: not a demo count of the supplement preset"):
        resolve_preset("supplement", demo_counts=[10, 30])


@pytest.mark.parametrize(
    "name,preset_name",
    [
        ("study", "study"),
        ("default", "default"),
        ("supplement/bc-rnn", "bc-rnn"),
        ("supplement/demos", "supplement"),
    ],
)
def test_the_committed_reports_were_made_by_this_code_s_presets(name, preset_name, monkeypatch):
    """A committed run's manifest names every run's hash: the code must still agree, or a resumed
    run would redo runs whose results it already has (and the committed tables would not be what
    the preset gives). Settings and task fields added later leave the recorded rows valid."""
    root = Path(__file__).parents[2]
    monkeypatch.setenv("POCR_TASKS_DIR", str(root / REPORT_TASKS[name]))
    manifest = json.loads((root / "reports" / name / "manifest.json").read_text())
    preset = PRESETS[preset_name]
    recorded = manifest["config_hashes"]
    for job in jobs_of(preset):
        assert recorded[row_path(Path("."), job).stem] == config_hash(preset.config, job), job
    assert manifest["config_digest"] == preset.config.digest()


def test_a_run_folder_starts_from_a_committed_report_s_rows(tmp_path, monkeypatch):
    """--rows-from: the committed study's finished rows are put where the sweep reads them back
    (its hashes hold on the task files it was made on, so none would run again); a row of another
    configuration is not."""
    root = Path(__file__).parents[2]
    monkeypatch.setenv("POCR_TASKS_DIR", str(root / REPORT_TASKS["study"]))
    committed = root / "reports" / "study" / "rows.json"
    rows = json.loads(committed.read_text())
    done = [r for r in rows if r["status"] == "done"]
    preset = PRESETS["study"]
    assert seed_rows(preset, tmp_path, committed) == len(done) > 0
    assert seed_rows(preset, tmp_path, committed) == 0  # already there
    hashes = {
        (j.task, j.method, j.seed, j.demos): (j, config_hash(preset.config, j)) for j in jobs_of(preset)
    }
    for row in done[:5]:
        job, digest = hashes[(row["task"], row["method"], row["seed"], row["demos"])]
        assert finished_row(row_path(tmp_path, job), digest, get_method(job.method)) == row
    other = tmp_path / "other.json"
    other.write_text(json.dumps([done[0] | {"config_hash": "0" * 16}]))
    assert seed_rows(preset, tmp_path / "fresh", other) == 0
    other.write_text("{}")
    with pytest.raises(UsageError, match="not a report's rows.json"):
        seed_rows(preset, tmp_path, other)


def test_a_run_folder_started_from_a_report_keeps_its_wall_time_and_explanations(tmp_path, monkeypatch):
    """A sweep continued in a new folder (another machine) takes over, with the rows, its
    report's record of the folder's invocations (the other presets' that ran there too, each
    summed apart) and the explanations of those rows; a sweep of another preset seeded from the
    same rows takes none of the study's invocations, and only the explanations of the runs the
    two share."""
    root = Path(__file__).parents[2]
    monkeypatch.setenv("POCR_TASKS_DIR", str(root / REPORT_TASKS["study"]))
    report = root / "reports" / "study"
    manifest = json.loads((report / "manifest.json").read_text())
    preset = PRESETS["study"]
    study = tmp_path / "study"
    seed_rows(preset, study, report / "rows.json")
    own = [i for i in manifest["invocations"] if i["preset_key"] == preset_key(preset)]
    carried = json.loads((study / "manifest.json").read_text())["invocations"]
    assert [i["id"] for i in carried] == [i["id"] for i in manifest["invocations"]]
    assert 0 < len(own) < len(carried)  # the VIMA ablation's and a sensitivity's ran there too
    folder_rows = [json.loads(p.read_text()) for p in sorted((study / "rows").glob("*.json"))]
    explanations = json.loads((report / "explain.json").read_text())["runs"]
    assert seed_explanations(study, report / "rows.json") == len(explanations) > 0
    assert seed_explanations(study, report / "rows.json") == 0  # already there
    assert len(read_explanations(study, folder_rows)) == len(explanations)
    # Summed as the sweep sums them: the wall time of the report, none counted twice.
    seed_rows(preset, study, report / "rows.json")
    assert (
        manifest_of(study / "manifest.json", preset, {}, [])["sweep_s_summed_over_invocations"]
        == (manifest["sweep_s_summed_over_invocations"])
    )
    supplement = tmp_path / "supplement"
    seed_rows(PRESETS["supplement"], supplement, report / "rows.json")
    assert not (supplement / "manifest.json").exists()
    shared = {(r["task"], r["method"], r["seed"]) for r in explanations} & {
        (j.task, j.method, j.seed) for j in jobs_of(PRESETS["supplement"]) if j.demos == 100
    }
    assert seed_explanations(supplement, report / "rows.json") == len(shared) == 12
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "rows.json").write_text((report / "rows.json").read_text())
    (tmp_path / "bad" / "manifest.json").write_text(json.dumps({"invocations": [1]}))
    with pytest.raises(UsageError, match="not a report's manifest"):
        seed_rows(preset, tmp_path / "fresh", tmp_path / "bad" / "rows.json")
    (tmp_path / "bad" / "explain.json").write_text(json.dumps({"runs": {"not": "a list"}}))
    with pytest.raises(UsageError, match="bad/explain.json is not a report's explain.json"):
        seed_explanations(study, tmp_path / "bad" / "rows.json")


def test_the_rows_on_the_faithful_tasks_hold_under_this_code():
    """reports/tasks: the study preset's runs on the tasks as they are; a resumed sweep must read
    every one of them back rather than run it again."""
    rows = json.loads((Path(__file__).parents[2] / "reports" / "tasks" / "rows.json").read_text())
    preset = PRESETS["study"]
    # Made with the study's configuration: every setting they recorded is the preset's (settings
    # added since, at their defaults, are not in them; the hashes below hold them to it).
    current = json.loads(json.dumps(preset.config.to_dict()))
    assert rows and all(recorded.items() <= current[s].items() for s, recorded in rows[0]["config"].items())
    for row in rows:
        job = Job(row["task"], row["method"], row["seed"], row["demos"])
        assert row["config_hash"] == config_hash(preset.config, job), job


@pytest.mark.parametrize("name", ["vima-ablation", "supplement", "bc-rnn"])
def test_a_preset_beside_the_study_reads_back_the_study_s_runs(name):
    """Run in the study's folder, these presets share its configuration, so each run they have
    in common with it has the same hash (it is read back, not run again)."""
    study = {(j.task, j.method, j.seed, j.demos): j for j in jobs_of(PRESETS["study"])}
    shared = [j for j in jobs_of(PRESETS[name]) if (j.task, j.method, j.seed, j.demos) in study]
    assert PRESETS[name].config == PRESETS["study"].config
    assert shared
    for job in shared:
        assert config_hash(PRESETS[name].config, job) == config_hash(PRESETS["study"].config, job)


def test_the_study_s_runs_of_a_task_made_again_from_nothing_are_its_committed_rows():
    """reports/study/from-nothing-close_box: the study's close_box runs made again in an empty
    folder, at one commit, from a fresh demo collection. Each is the committed row's outcome bit
    for bit, though those were made at several commits, on two machines."""
    root = Path(__file__).parents[2] / "reports" / "study"
    outcome = ("config_hash", "final_rollouts", "curve", "final_loss", "first_keyframe_error_m")
    committed = {
        (r["task"], r["method"], r["seed"], r["demos"]): r
        for r in json.loads((root / "rows.json").read_text())
    }
    again = json.loads((root / "from-nothing-close_box" / "rows.json").read_text())
    done = [r for r in again if r["status"] == "done"]
    assert len(done) == 39 and {r["task"] for r in again} == {"close_box"}
    for row in done:
        before = committed[(row["task"], row["method"], row["seed"], row["demos"])]
        assert row["commit"] != before["commit"]  # made anew
        assert {k: row[k] for k in outcome} == {k: before[k] for k in outcome}, (row["method"], row["seed"])
