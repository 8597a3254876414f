"""Counterfactual replays: deterministic, neutral where the part was right already, and fixing a
planted fault by the swap of the part that has it, not by another."""

import numpy as np
import pytest
import torch

from pocr_bench.bench.methods import get_method
from pocr_bench.demos.dataset import collect
from pocr_bench.demos.expert import resolve_waypoint
from pocr_bench.learn.evaluate import Observer, SlotTruth, evaluate, evaluation_seeds
from pocr_bench.learn.replay import replay, rerun_original
from pocr_bench.learn.representations import SlotConfig, SlotRepresentation
from pocr_bench.learn.train import encode_actions
from pocr_bench.sim.env import KeyframeEnv
from pocr_bench.where.gt import GroundTruthSegmenter
from pocr_bench.where.pipeline import WhereConfig


@pytest.fixture(scope="module")
def close_box(tmp_path_factory):
    """A GT-mask slot observer of close_box, its env, and the box's slot."""
    folder = tmp_path_factory.mktemp("demos")
    collect("close_box", 2, seed=0, out_dir=folder, image_size=64, progress=False)
    representation = SlotRepresentation.from_demos(
        folder / "close_box.h5", SlotConfig(WhereConfig("gt"), what="none")
    )
    observer = Observer(get_method("pocr/gt-none"), representation=representation)
    env = KeyframeEnv("close_box", image_size=64)
    box = next(i for i, name in env.objects.items() if name == "box")
    slot = int(np.nonzero(SlotTruth.of(env, observer).slot_objects == box)[0][0])
    yield observer, env, box, slot
    env.close()


class ReadsTheBoxSlot(torch.nn.Module):
    """A stand-in for a trained slot policy, through the same interface: the expert's keyframe for
    the step while the box's slot holds a mask, and 30 cm above it when the slot is empty."""

    recurrent = False

    def __init__(self, env, slot: int):
        super().__init__()
        self.env, self.slot = env, slot
        self.register_buffer("device_marker", torch.zeros(1))

    def act(self, inputs, state=None):
        step = state or 0
        action = resolve_waypoint(self.env, self.env.task.expert[min(step, len(self.env.task.expert) - 1)])
        if inputs["slots"][0, self.slot, -1] < 0.5:  # the box is in no slot: the policy is lost
            action = action.copy()
            action[2] += 0.3
        return torch.from_numpy(encode_actions(action[None].astype(np.float64))), step + 1


class DropsTheBox:
    """The ground-truth segmenter, except that the box is missing from every frame after the
    first of an episode (``reset`` starts the next)."""

    def __init__(self, robot: int, box: int):
        self.truth, self.box, self.frames = GroundTruthSegmenter(robot), box, 0

    def reset(self):
        self.frames = 0

    def propose(self, rgb, seg):
        self.frames += 1
        return self.truth.propose(rgb, np.where(seg == self.box, 0, seg) if self.frames > 1 else seg)


def test_a_replay_without_a_swap_and_a_gt_mask_swap_of_a_gt_method_change_nothing(close_box):
    observer, env, _, slot = close_box
    policy = ReadsTheBoxSlot(env, slot)
    seed = evaluation_seeds(1)[0]
    original = evaluate([env], policy, observer, [seed])
    for _ in range(2):  # deterministic: the same seed and swap give the same outcome
        success, actions = rerun_original(env, policy, observer, seed)
        assert success == original.successes[0]
        assert all(np.array_equal(a, b) for a, b in zip(actions, original.actions[0]))
        swapped = replay(env, policy, observer, seed, "gt_masks", 0)
        assert swapped.made and swapped.success == original.successes[0]
        assert len(swapped.actions) == len(original.actions[0])
        assert all(np.array_equal(a, b) for a, b in zip(swapped.actions, original.actions[0]))


def test_a_planted_segmentation_fault_is_fixed_by_gt_masks_and_not_by_the_expert(close_box):
    observer, env, box, slot = close_box
    policy = ReadsTheBoxSlot(env, slot)
    robot = next(i for i, name in env.objects.items() if name == "robot")
    pipeline = observer.representation.pipeline
    honest, pipeline.segmenter = pipeline.segmenter, DropsTheBox(robot, box)
    try:
        seed = evaluation_seeds(1)[0]
        original = evaluate([env], policy, observer, [seed])
        assert original.successes == [False]
        (attribution,) = original.attributions
        assert (
            attribution.kind == "segmentation_miss" and attribution.step == 1 and attribution.object == "box"
        )
        outcomes = {}
        for swap in ("gt_masks", "expert_keyframe", "gt_binding"):
            pipeline.segmenter.reset()
            outcomes[swap] = replay(env, policy, observer, seed, swap, attribution.step)
        assert outcomes["gt_masks"].made and outcomes["gt_masks"].success
        assert outcomes["expert_keyframe"].made and not outcomes["expert_keyframe"].success
        assert not outcomes["gt_binding"].success  # no proposal covers the box: nothing to bind
    finally:
        pipeline.segmenter = honest


def test_explain_refuses_a_folder_without_rows_and_a_row_of_other_code(tmp_path):
    import json
    import subprocess
    import sys

    from pocr_bench.bench.sweep import jobs_of, resolve_preset, row_path

    def explain(out):
        command = [sys.executable, "-m", "pocr_bench.cli", "explain", "--out", str(out), "--preset", "smoke"]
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
