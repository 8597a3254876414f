"""The run configuration tree: overrides, validation and what the row hash depends on."""

import re

import pytest

from pocr_bench.bench.presets import PRESETS, Job, jobs_of, resolve_preset
from pocr_bench.bench.rows import config_hash
from pocr_bench.config import RunConfig, flatten, with_overrides
from pocr_bench.errors import UsageError

from .runs import run_smoke


def test_overrides_reach_any_leaf_with_its_type():
    config = with_overrides(
        RunConfig(),
        [
            "train.learning_rate=1e-3",
            "policy.hidden=128,64",
            "where.position_weight=0.5",
            "what.pca_dims=0",
            "policy.proprio=pose+gripper",
            "data.demos=7",
        ],
    )
    assert (
        config.train.learning_rate == 1e-3
        and config.policy.hidden == (128, 64)
        and config.where.position_weight == 0.5
    )
    assert config.what.pca_dims == 0 and config.policy.proprio == "pose+gripper" and config.data.demos == 7
    assert with_overrides(RunConfig(), ["where.screening=none"]).where.screening is None
    assert with_overrides(RunConfig(), ["where.include_robot=false"]).where.include_robot is False


@pytest.mark.parametrize(
    "assignment, needle",
    [
        ("train.learnig_rate=1", "unknown setting 'learnig_rate' in train"),
        ("trian.steps=1", "unknown setting 'trian' in the run configuration"),
        ("train.steps=many", "train.steps=many: expected an int"),
        ("train.steps=0", "train.steps = 0: must be in 1..100,000,000"),
        ("evaluation.parallel_episodes=0", "evaluation.parallel_episodes = 0: must be in 1..256"),
        ("train.learning_rate=nan", "expected a float"),
        ("train.learning_rate=-1", "must be a positive number"),
        ("policy.proprio=joints", "choose one of gripper, pose+gripper"),
        ("train=3", "train is a group"),
        ("train.steps.x=3", "is a value, not a group"),
        ("steps", "expected KEY=VALUE"),
        ("where.include_robot=perhaps", "expected a bool"),
    ],
)
def test_bad_overrides_name_the_key(assignment, needle):
    with pytest.raises(UsageError, match=None) as error:
        with_overrides(RunConfig(), [assignment])
    assert needle in str(error.value)


def test_bad_set_on_the_command_line_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "never"
    result = run_smoke(out, "--set", "train.stepz=3", timeout=120)
    assert (
        result.returncode == 2
        and result.stderr.count("\n") == 1
        and "unknown setting 'stepz'" in result.stderr
    )
    assert not out.exists()


def test_every_setting_changes_the_hash_and_the_job_lists_do_not():
    preset = PRESETS["smoke"]
    job = jobs_of(preset)[0]
    base = config_hash(preset.config, job)
    for key, value in flatten(preset.config).items():
        changed = {
            bool: lambda v: not v,
            int: lambda v: v + 1,
            float: lambda v: v * 2 + 1e-3,
            str: None,
            tuple: lambda v: v + (8,),
        }
        if isinstance(value, str) or value is None:
            continue  # choices are covered below
        # Each change stays valid: the attention's width a multiple of its heads, the overlaps
        # fractions, the feature stride one the encoder has.
        stays_valid = {
            "policy.attention_width": lambda v: v + 4,
            "policy.attention_heads": lambda v: 2 * v,
            "where.max_mask_overlap": lambda v: v / 2,
            "where.max_background_overlap": lambda v: v / 2,
            "where.feature_stride": lambda v: 2 * v,
        }
        new = stays_valid.get(key, changed[type(value)])(value)
        text = ",".join(map(str, new)) if isinstance(new, tuple) else str(new)
        config = with_overrides(preset.config, [f"{key}={text}"])
        assert config_hash(config, job) != base, key
    assert config_hash(with_overrides(preset.config, ["policy.proprio=pose+gripper"]), job) != base
    assert config_hash(with_overrides(preset.config, ["what.precision=bf16"]), job) != base
    # Adding a method or a seed leaves the finished rows' hashes alone.
    wider = resolve_preset("smoke", methods=[*preset.methods, "pocr/gt-none"], seeds=[0, 1])
    assert config_hash(wider.config, job) == base
    assert config_hash(preset.config, Job(job.task, job.method, 1, job.demos)) != base


def test_the_task_s_definition_and_the_keyframe_rule_are_hashed(tmp_path, monkeypatch):
    from pocr_bench.bench.rows import task_definition
    from pocr_bench.demos import keyframes
    from pocr_bench.task.spec import tasks_dir

    text = (tasks_dir() / "close_box.toml").read_text()
    here, there = tmp_path / "a" / "close_box.toml", tmp_path / "b" / "close_box.toml"
    for path in (here, there):
        path.parent.mkdir()
        path.write_text(text)
    config = PRESETS["smoke"].config
    job = Job(str(here), "state", 0, 2)
    base = config_hash(config, job)
    # Where the file lies and how it is laid out do not matter; what it says does.
    assert task_definition(str(there)) == task_definition(str(here))
    here.write_text("# a comment\n\n" + text)
    assert config_hash(config, job) == base
    assert "max_keyframes = 7" in text
    here.write_text(text.replace("max_keyframes = 7", "max_keyframes = 8"))
    assert config_hash(config, job) != base
    here.write_text(text)
    assert config_hash(config, job) == base
    monkeypatch.setattr(keyframes, "KEYFRAME_RULE", "another rule")
    assert config_hash(config, job) != base


def test_resolve_preset_applies_overrides_and_narrows():
    preset = resolve_preset("default", tasks=["close_box"], methods=["state"], overrides=["train.steps=10"])
    assert preset.tasks == ("close_box",) and preset.methods == ("state",) and preset.config.train.steps == 10
    assert preset.demo_tasks == () and [j.demos for j in jobs_of(preset)] == [
        preset.config.data.demos
    ]  # no demo-count jobs
    with pytest.raises(UsageError, match="unknown preset"):
        resolve_preset("huge")


# The task files each committed report was made on (the earlier tasks' study keeps its own,
# reports/earlier/study/tasks, and was made by an earlier preset).
REPORT_TASKS = {"study": "tasks", "default": "tasks"}


@pytest.mark.parametrize("name", ["study", "default"])
def test_the_committed_reports_were_made_by_this_code_s_presets(name, monkeypatch):
    """A committed run's manifest names every run's hash: the code must still agree, or a resumed
    run would redo runs whose results it already has (and the committed tables would not be what
    the preset gives). Settings and task fields added later leave the recorded rows valid."""
    import json
    from pathlib import Path

    from pocr_bench.bench.rows import row_path

    root = Path(__file__).parent.parent
    monkeypatch.setenv("POCR_TASKS_DIR", str(root / REPORT_TASKS[name]))
    manifest = json.loads((root / "reports" / name / "manifest.json").read_text())
    preset = PRESETS[name]
    recorded = manifest["config_hashes"]
    for job in jobs_of(preset):
        assert recorded[row_path(Path("."), job).stem] == config_hash(preset.config, job), job
    assert manifest["config_digest"] == preset.config.digest()


@pytest.mark.parametrize(
    "assignment, needle",
    [
        ("data.collection_seed=-1", "data.collection_seed = -1: must be in 0..1000000000"),
        ("data.collection_seed=100000000000000000", "must be in 0..1000000000"),
        (
            "policy.attention_width=250",
            "policy.attention_width = 250 is not a multiple of policy.attention_heads = 4",
        ),
        # Collection seed 10's episodes would be the evaluation's scenes.
        ("data.collection_seed=10", "data.collection_seed = 10: its episodes' seeds are the evaluation's"),
        # Every size has a top: past it a typo would be an allocation failure inside torch.
        (
            "policy.hidden=200000,200000",
            "policy.hidden = (200000, 200000): needs 1..16 widths, each in 1..65,536",
        ),
        ("data.demos=20000", "data.demos = 20000: must be in 1..10,000"),
        ("evaluation.final_episodes=1000000", "evaluation.final_episodes = 1000000: must be in 1..100,000"),
        ("where.num_slots=100000", "where.num_slots = 100000: must be in 1..256"),
        ("what.pca_dims=-1", "what.pca_dims = -1: must be in 0..65,536"),
    ],
)
def test_values_no_run_can_use_are_refused_naming_the_key(assignment, needle):
    with pytest.raises(UsageError, match=re.escape(needle)):
        with_overrides(PRESETS["smoke"].config, [assignment])


def test_a_run_folder_starts_from_a_committed_report_s_rows(tmp_path, monkeypatch):
    """--rows-from: the committed study's finished rows are put where the sweep reads them back
    (its hashes hold on the task files it was made on, so none would run again); a row of another
    configuration is not."""
    import json
    from pathlib import Path

    from pocr_bench.bench.methods import get_method
    from pocr_bench.bench.rows import finished_row, row_path, seed_rows

    root = Path(__file__).parent.parent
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


def test_the_rows_on_the_faithful_tasks_hold_under_this_code():
    """reports/tasks: the study preset's runs on the tasks as they are; a resumed sweep must read
    every one of them back rather than run it again."""
    import json
    from pathlib import Path

    from pocr_bench.bench.presets import Job

    rows = json.loads((Path(__file__).parent.parent / "reports" / "tasks" / "rows.json").read_text())
    preset = PRESETS["study"]
    assert rows and all(r["config"] == json.loads(json.dumps(preset.config.to_dict())) for r in rows[:1])
    for row in rows:
        job = Job(row["task"], row["method"], row["seed"], row["demos"])
        assert row["config_hash"] == config_hash(preset.config, job), job


def test_collection_and_evaluation_seeds_are_disjoint_by_construction():
    from pocr_bench.demos.dataset import episode_seed
    from pocr_bench.learn.evaluate import evaluation_seeds
    from pocr_bench.seeds import SEED_STRIDE

    evaluation = set(evaluation_seeds(SEED_STRIDE))
    for seed in (0, 1, 9, 11, 10**9):
        attempts = {episode_seed(seed, j) for j in (0, 1, SEED_STRIDE - 1)}
        assert not attempts & evaluation, seed
    with pytest.raises(ValueError, match="in the evaluation's seeds"):
        episode_seed(10, 0)
    with pytest.raises(ValueError, match="in the evaluation's seeds"):
        episode_seed(9, SEED_STRIDE)  # would be the first evaluation seed
    with pytest.raises(ValueError, match="at most 100000 have seeds of their own"):
        evaluation_seeds(SEED_STRIDE + 1)
