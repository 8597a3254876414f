"""Counterfactual replays: deterministic, neutral where the part was right already, and fixing a
planted fault by the swap of the part that has it, not by another."""

import numpy as np
import pytest

from pocr_bench.learn.evaluate import evaluate, evaluation_seeds
from pocr_bench.learn.replay import replay, rerun_original
from pocr_bench.viz import layout

from ..planted import DropsTheBox, ReadsTheBoxSlot, close_box_observer, planted_replay_recording
from ..viz.recordings import read_entities, timed


@pytest.fixture(scope="module")
def close_box(tmp_path_factory):
    """A GT-mask slot observer of close_box, its env, and the box's slot."""
    observer, env, box, slot = close_box_observer(tmp_path_factory.mktemp("demos"))
    yield observer, env, box, slot
    env.close()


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


def test_a_replay_recording_shows_the_original_and_each_swap_from_its_branching_step(close_box, tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk is not installed")

    failure, path = planted_replay_recording(*close_box, tmp_path / "close_box-seed1000000.rrd")
    assert failure["fixed_by"] == ["gt_masks"]
    rows = read_entities(path)
    frames = {tree: sorted(timed(rows[f"{tree}/camera/rgb"], "step")) for tree in layout.replay_trees(2)}
    chosen = {
        swap: min(
            r["start"]
            for r in failure["replays"]
            if r["swap"] == swap and r["success"] == (swap == "gt_masks")
        )
        for swap in ("gt_masks", "gt_binding", "expert_keyframe")
    }
    assert frames["original"][0] == 0
    for swap, start in chosen.items():
        assert frames[swap][0] == start, f"{swap} is drawn before it branches (from step {frames[swap][0]})"
    # The fixed replay ends in success, sooner than the original's failure; the others fail.
    successes = {tree: timed(rows[f"{tree}/metrics/success"], "Scalars:scalars") for tree in frames}
    assert [v for (v,) in successes["gt_masks"].values()] == [1.0]
    assert all(
        [v for (v,) in successes[t].values()] == [0.0] for t in ("original", "gt_binding", "expert_keyframe")
    )
    assert frames["gt_masks"][-1] < frames["original"][-1]
    # Where each replay parts is marked in its tree and in the log beside the trees, at that step.
    parts = sorted((row["step"], row["TextLog:text"][0]) for row in rows[layout.REPLAYS])
    assert parts == [
        (0, "gt_binding from step 0: acts as the original throughout, and fails"),
        (1, "expert_keyframe from step 1: parts from the original at step 1, and fails"),
        (1, "gt_masks from step 0: parts from the original at step 1, and succeeds"),
    ]
    texts = {(row["step"], row["TextLog:text"][0]) for row in rows["gt_masks/events"]}
    assert (1, "gt_masks from step 0: parts from the original at step 1, and succeeds") in texts
    assert (tmp_path / f"{layout.application_id('replay', 2)}.rbl").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
