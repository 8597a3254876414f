"""The run configuration tree: overrides, validation and what the row hash depends on."""

import re

import pytest

from pocr_bench.bench.presets import PRESETS
from pocr_bench.config import RunConfig, with_overrides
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
        ("train.max_grad_norm=-1", "train.max_grad_norm = -1.0: must be a number >= 0 (0: no clipping)"),
    ],
)
def test_values_no_run_can_use_are_refused_naming_the_key(assignment, needle):
    with pytest.raises(UsageError, match=re.escape(needle)):
        with_overrides(PRESETS["smoke"].config, [assignment])
