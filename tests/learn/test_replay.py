"""Counterfactual replays: deterministic, neutral where the part was right already, and fixing a
planted fault by the swap of the part that has it, not by another."""

import numpy as np
import pytest

from pocr_bench.learn.evaluate import evaluate, evaluation_seeds
from pocr_bench.learn.replay import replay, rerun_original

from ..planted import DropsTheBox, ReadsTheBoxSlot, close_box_observer, planted_replay_recording
from ..runs import cli_command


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


def test_explain_refuses_a_folder_without_rows_and_a_row_of_other_code(tmp_path):
    import json
    import subprocess

    from pocr_bench.bench.presets import jobs_of, resolve_preset
    from pocr_bench.bench.rows import row_path

    def explain(out):
        command = cli_command("explain", "--out", str(out), "--preset", "smoke")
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


def test_a_replay_recording_shows_the_original_and_each_swap_from_its_branching_step(close_box, tmp_path):
    pytest.importorskip("rerun", reason="rerun-sdk is not installed")
    from pocr_bench.viz import layout

    from ..viz.recordings import read_entities, timed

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


@pytest.mark.slow
def test_explain_replays_a_finished_run_records_its_failures_and_resumes(tmp_path):
    """A smoke run's slot rows explained end to end: the report, a replay recording per failure
    asked for, and a second invocation that reads everything back instead of training again."""
    import json
    import subprocess

    from ..runs import run_smoke

    out = tmp_path / "run"
    ran = run_smoke(out, "--methods", "pocr/gt-effnet", "state")
    assert ran.returncode == 0, ran.stderr
    command = cli_command("explain", "--out", str(out), "--preset", "smoke")
    command += ["--methods", "pocr/gt-effnet", "state", "--rerun-episodes", "1", "--no-progress"]
    nothing_yet = subprocess.run(command + ["--report-only"], capture_output=True, text=True, timeout=300)
    assert nothing_yet.returncode == 2 and nothing_yet.stderr.count("\n") == 1, nothing_yet.stderr
    assert "no explanations of these runs yet" in nothing_yet.stderr
    first = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr
    report = json.loads((out / "reports" / "explain.json").read_text())
    runs = {run["method"]: run for run in report["runs"]}
    assert runs["state"]["swaps"] == ["expert_keyframe"] and "no slots" in runs["state"]["note"]
    assert runs["pocr/gt-effnet"]["swaps"] == ["gt_masks", "gt_binding", "expert_keyframe"]
    for run in runs.values():
        assert len(run["failures"]) == round((1 - run["final_success"]) * 2)  # the smoke's 2 final rollouts
    recorded = sorted((out / "rerun" / "explain").rglob("*.rrd"))
    assert len(recorded) == sum(min(len(run["failures"]), 1) for run in runs.values())
    written = {path: path.stat().st_mtime_ns for path in recorded}
    assert "explain: 2 run(s) replayed, 0 read back" in first.stderr
    again = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "reports" / "explain.json").read_text())["runs"] == report["runs"]
    assert {path: path.stat().st_mtime_ns for path in recorded} == written
    assert "explain: 0 run(s) replayed, 2 read back, 0 replay recording(s) written" in again.stderr
    tables = subprocess.run(command + ["--report-only"], capture_output=True, text=True, timeout=300)
    assert (
        tables.returncode == 0
        and json.loads((out / "reports" / "explain.json").read_text())["runs"] == report["runs"]
    )
