"""Result rows: what a run's hash covers."""

from pocr_bench.bench.presets import PRESETS, Job, jobs_of, resolve_preset
from pocr_bench.bench.rows import config_hash
from pocr_bench.config import flatten, with_overrides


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
