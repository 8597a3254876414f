"""`pocr-bench diagnose`: held-out losses per keyframe and rollouts beside the expert's."""

import dataclasses
import shutil

import h5py
import pytest

import pocr_bench
from pocr_bench.bench.diagnose import diagnose, failure_against_expert
from pocr_bench.bench.presets import PRESETS
from pocr_bench.config import with_overrides
from pocr_bench.demos.expert import expert_rollout
from pocr_bench.errors import UsageError
from pocr_bench.what.weights import WeightsError

from ..checkpoints import save_official


def test_diagnose_reports_held_out_losses_per_keyframe_and_rollouts(smoke_run, tmp_path):
    out, _, _ = smoke_run
    config = with_overrides(PRESETS["smoke"].config, ["train.steps=40"])
    report = diagnose(
        out / "demos" / "pick_up_cup.h5", "state", config, held_out=1, rollouts=1, cache=tmp_path
    )
    assert [c["step"] for c in report["loss_curve"]] == [10, 20, 30, 40] and report["train_demos"] == 3
    assert report["loss_curve"][-1]["train_mse"] < report["loss_curve"][0]["train_mse"]  # it learns
    assert (
        report["held_out_per_keyframe"][0]["keyframes_reached"] == 0 and report["held_out"]["position_m"] > 0
    )
    assert set(report) >= {"rollouts/pick_up_cup", "rollouts/pick_up_cup_novel_distractors"}
    rollouts = report["rollouts/pick_up_cup"]
    # A policy of 40 steps fails: its rollout is set beside the expert's on the same seed.
    assert rollouts["success"] == 0 and len(rollouts["failures"]) == 1
    (failure,) = rollouts["failures"]
    assert failure["seed"] == 1_000_000 and failure["expert_success"] and failure["steps"]
    assert {"position_cm", "rotation_deg", "gripper_agrees"} <= set(failure["steps"][0])
    with pytest.raises(UsageError, match="held-out 4 leaves none"):
        diagnose(out / "demos" / "pick_up_cup.h5", "state", config, held_out=4, rollouts=0, cache=tmp_path)
    # A configuration of other frames than the file's would train on what the file does not hold.
    smaller = dataclasses.replace(config, data=dataclasses.replace(config.data, image_size=64))
    with pytest.raises(
        UsageError, match="holds 128-pixel frames, but the configuration's data.image_size is 64"
    ):
        diagnose(out / "demos" / "pick_up_cup.h5", "state", smaller, held_out=1, rollouts=0, cache=tmp_path)
    # A file whose keyframes another rule found (an older collection) is refused, not trained on.
    older = tmp_path / "older.h5"
    shutil.copy(out / "demos" / "pick_up_cup.h5", older)
    with h5py.File(older, "r+") as f:
        del f["data"].attrs["keyframe_rule"]
    with pytest.raises(UsageError, match="keyframes found by the rule None.*collect the demos again"):
        diagnose(older, "state", config, held_out=1, rollouts=0, cache=tmp_path)


def test_the_expert_s_own_reached_poses_are_no_distance_from_the_expert():
    env = pocr_bench.make_env("close_box", image_size=32)
    try:
        reached, success = expert_rollout(env, 7)
        assert success and len(reached) == 3  # close_box's three keyframes
        same = failure_against_expert(env, 7, reached)
        assert same["expert_success"] and all(
            s["position_cm"] == 0 and s["rotation_deg"] == 0 and s["gripper_agrees"] for s in same["steps"]
        )
        moved = [a.copy() for a in reached]
        moved[1][0] += 0.02
        moved[2][7] = 1 - moved[2][7]
        steps = failure_against_expert(env, 7, moved)["steps"]
        assert steps[1]["position_cm"] == pytest.approx(2.0, abs=1e-3) and not steps[2]["gripper_agrees"]
    finally:
        env.close()


def test_diagnose_refuses_a_checkpoint_that_run_refuses(smoke_run, tmp_path):
    out, _, _ = smoke_run
    save_official("imagenet", tmp_path / "weights")  # random weights: not the published file
    with pytest.raises(
        WeightsError, match=r"resnet50-0676ba61.pth for 'imagenet' is not the file .*MISMATCH"
    ):
        diagnose(
            out / "demos" / "pick_up_cup.h5",
            "imagenet",
            PRESETS["smoke"].config,
            held_out=1,
            rollouts=0,
            cache=tmp_path / "cache",
            weights_dir=tmp_path / "weights",
        )
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").rglob("*.npz"))
