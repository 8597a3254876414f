"""Result rows: what a run's hash covers, the weights a run needs, and a row from elsewhere
checked field by field."""

import json

import pytest

from pocr_bench.bench.methods import get_method
from pocr_bench.bench.presets import PRESETS, Job, jobs_of, resolve_preset
from pocr_bench.bench.rows import (
    config_hash,
    manifest_of,
    missing_weights,
    preset_key,
    row_problem,
    segmenters_used,
    task_definition,
    write_manifest,
)
from pocr_bench.config import flatten, with_overrides
from pocr_bench.demos import keyframes
from pocr_bench.task.spec import tasks_dir
from pocr_bench.what import weights

from ..runs import committed_row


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


def test_an_optional_side_file_is_not_required(tmp_path):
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
    found = row_problem(committed_row(**changes))
    assert found == problem if problem is None else problem in found


def test_the_segmenter_checks_a_sweep_needs_are_its_slot_rows_masks_screened_as_they_were():
    rows = [
        {"task": "pick_up_cup", "method": method, "status": "done"}
        for method in (
            "pocr/felzenszwalb-effnet",
            "pocr/felzenszwalb-none",
            "pocr/felzenszwalb-effnet/no-screen",
            "pocr/gt-effnet",
            "effnet",
        )
    ] + [{"task": "close_box", "method": "pocr/felzenszwalb-effnet", "status": "failed"}]
    assert segmenters_used(rows) == [
        ("pick_up_cup", "felzenszwalb", None),
        ("pick_up_cup", "felzenszwalb", False),
    ]


def test_presets_sharing_a_folder_each_keep_their_own_wall_time(tmp_path):
    """The VIMA ablation runs in the study's folder: the manifest keeps every invocation, and
    each preset's view sums its own (an invocation from before the keys counts for both)."""
    study, ablation = PRESETS["study"], PRESETS["vima-ablation"]
    path = tmp_path / "manifest.json"
    legacy = {"id": "0", "sweep_s": 3.0}
    path.write_text(json.dumps({"invocations": [legacy]}))
    for number, (preset, seconds) in enumerate([(study, 10.0), (ablation, 5.0), (study, 20.0)], 1):
        invocation = {"id": str(number), "preset_key": preset_key(preset), "sweep_s": seconds}
        write_manifest(path, preset, {}, [], invocation)
    assert preset_key(study) != preset_key(ablation)
    assert manifest_of(path, study, {}, [])["sweep_s_summed_over_invocations"] == 33.0
    assert manifest_of(path, ablation, {}, [])["sweep_s_summed_over_invocations"] == 8.0
    assert [i["id"] for i in manifest_of(path, ablation, {}, [])["invocations"]] == ["0", "1", "2", "3"]
    # An invocation on some of the study's jobs (`--methods`, `--seeds`) is the study's; one
    # with jobs the study lacks, or under another setting, is another sweep.
    narrowed = resolve_preset("study", methods=["state", "effnet"], seeds=[2])
    assert preset_key(narrowed) == preset_key(study)
    write_manifest(path, narrowed, {}, [], {"id": "4", "preset_key": preset_key(narrowed), "sweep_s": 7.0})
    assert manifest_of(path, study, {}, [])["sweep_s_summed_over_invocations"] == 40.0
    assert preset_key(resolve_preset("study", seeds=[0, 3])) != preset_key(study)
    assert preset_key(resolve_preset("study", seeds=[0], overrides=["train.steps=10"])) != preset_key(study)
    assert resolve_preset("study") == study
