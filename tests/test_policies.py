"""Policies, the BC loop and the runner."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from pocr_bench.config import PolicyConfig, TrainConfig
from pocr_bench.methods import METHODS, get_method
from pocr_bench.policies import ACTION_DIM, POLICIES, build_policy
from pocr_bench.train import decode_action, encode_actions, sequences, train


def _examples(n=6, k=5, d=12, size=32, seed=0):
    rng = np.random.default_rng(seed)
    masks = np.zeros((n, k, size, size), dtype=bool)
    masks[:, :3, 4:20, 6:24] = True  # three valid slots, two empty
    crops = np.zeros((n, k, 32, 32, 3), dtype=np.uint8)
    crops[:, :3] = rng.integers(1, 255, (n, 3, 32, 32, 3))
    return {
        "proprio": rng.normal(size=(n, 2)).astype(np.float32),
        "slots": rng.normal(size=(n, k, d)).astype(np.float32),
        "features": rng.normal(size=(n, 40)).astype(np.float32),
        "rgb": rng.integers(0, 255, (n, size, size, 3), dtype=np.uint8),
        "masks": masks,
        "crops": crops,
    }


NEEDS = {
    "slot_mlp": ("slots",), "slot_attention": ("slots",), "flat_mlp": ("features",), "scratch_flat": ("rgb",),
    "scratch_slots": ("slots", "rgb", "masks"), "vima": ("slots", "crops"), "rnn": ("slots",),
}


def _only(examples, kind):
    return {k: examples[k] for k in ("proprio", *NEEDS[kind])}


def _batch(examples, kind):
    return {k: torch.from_numpy(v) for k, v in _only(examples, kind).items()}


@pytest.mark.parametrize("kind", POLICIES)
def test_policy_shapes(kind):
    examples = _examples()
    policy = build_policy(kind, _only(examples, kind), PolicyConfig(scratch_image_size=32))
    batch = _batch(examples, kind)
    if policy.recurrent:  # (B, T, ...) in, (B, T, 10) out
        batch = {k: v[None].expand(2, *v.shape) for k, v in batch.items()}
        assert policy(batch).shape == (2, 6, ACTION_DIM)
    else:
        assert policy(batch).shape == (6, ACTION_DIM)
    assert policy.act({k: v[:1] for k, v in _batch(examples, kind).items()}).shape == (1, ACTION_DIM)


@pytest.mark.parametrize("kind", ["slot_attention", "vima"])
def test_set_policies_ignore_slot_order(kind):
    torch.manual_seed(0)
    examples = _examples()
    policy = build_policy(kind, _only(examples, kind)).eval()
    batch = _batch(examples, kind)
    order = torch.tensor([2, 0, 4, 1, 3])
    shuffled = {k: (v[:, order] if k != "proprio" else v) for k, v in batch.items()}
    torch.testing.assert_close(policy(batch), policy(shuffled), atol=1e-4, rtol=1e-4)
    mlp = build_policy("slot_mlp", _only(examples, "slot_mlp")).eval()
    assert not torch.allclose(mlp(batch), mlp(shuffled))  # the MLP does see order


def test_recurrent_policy_steps_match_the_whole_sequence():
    torch.manual_seed(0)
    examples = _examples()
    policy = build_policy("rnn", _only(examples, "rnn")).eval()
    batch = {k: torch.from_numpy(examples[k])[None] for k in ("proprio", "slots")}  # one sequence of 6 steps
    whole = policy(batch)[0]
    policy.reset()
    stepped = torch.cat([policy.act({k: v[:, t] for k, v in batch.items()}) for t in range(6)])
    torch.testing.assert_close(whole, stepped, atol=1e-5, rtol=1e-5)
    policy.reset()
    assert torch.allclose(policy.act({k: v[:, 0] for k, v in batch.items()}), whole[:1], atol=1e-5)


def test_inputs_are_standardised_inside_the_policy():
    examples = _examples()
    examples["slots"][..., 0] = 1.0  # a constant feature (a slot that is always valid) is only centred
    policy = build_policy("slot_mlp", examples)
    standardised = policy.standardize({k: torch.from_numpy(v) for k, v in examples.items()})
    np.testing.assert_allclose(standardised["slots"].mean((0, 1)).numpy(), 0, atol=1e-5)
    assert torch.all(standardised["slots"][..., 0] == 0)
    np.testing.assert_allclose(standardised["proprio"].std(0, unbiased=False).numpy(), 1, atol=1e-4)
    assert torch.equal(standardised["rgb"], torch.from_numpy(examples["rgb"]))  # pixels are left to the CNNs


def test_proprioception_counts_the_keyframes_reached():
    from pocr_bench.inputs import keyframes_done, policy_inputs
    from pocr_bench.methods import get_method

    episodes = np.array([0, 0, 0, 1, 1])
    done = keyframes_done(episodes, np.array([False, True, True, False, True]))
    assert done.tolist() == [0, 1, 2, 0, 1]  # a rollout's step counter at the same states
    proprio = np.arange(40, dtype=np.float32).reshape(5, 8)
    inputs = policy_inputs(get_method("effnet"), {"features": np.zeros((5, 3))}, None, proprio, done)
    # By default the finger opening and the count, as ARM gives: the end-effector pose is left out.
    assert inputs["proprio"].tolist() == [[7, 0], [15, 1], [23, 2], [31, 0], [39, 1]]
    with_pose = policy_inputs(get_method("effnet"), {"features": np.zeros((5, 3))}, None, proprio, done, "pose+gripper")
    assert with_pose["proprio"].shape == (5, 9) and with_pose["proprio"][:, :8].tolist() == proprio.tolist()


def test_rnn_sequences_follow_demo_augmentation():
    episodes = np.array([0, 0, 0, 0, 1, 1, 1])
    is_keyframe = np.array([False, True, False, True, False, False, True])
    rows = sequences(episodes, is_keyframe)
    # From each non-keyframe start: the start, then the episode's later keyframes.
    assert rows.tolist() == [[0, 1, 3], [2, 3, -1], [4, 6, -1], [5, 6, -1]]


def test_action_encoding_round_trips():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    quats = Rotation.random(20, random_state=1).as_quat()
    actions = np.hstack([rng.uniform((0.3, -0.3, 0.0), (0.7, 0.3, 0.4), (20, 3)), quats, rng.integers(0, 2, (20, 1))])
    for action, target in zip(actions, encode_actions(actions)):
        decoded = decode_action(target)
        np.testing.assert_allclose(decoded[:3], action[:3], atol=1e-5)
        assert abs(abs(np.dot(decoded[3:7], action[3:7])) - 1) < 1e-5
        assert decoded[7] == action[7]


def test_training_is_deterministic_and_learns():
    rng = np.random.default_rng(0)
    slots = rng.normal(size=(64, 4, 6)).astype(np.float32)
    inputs = {"slots": slots, "proprio": rng.normal(size=(64, 2)).astype(np.float32)}
    actions = np.hstack([0.5 + 0.1 * slots[:, 0, :3], np.tile([1.0, 0, 0, 0], (64, 1)), (slots[:, 1, :1] > 0)])
    curves = []
    for _ in range(2):
        calls = []
        _, result = train("slot_attention", inputs, actions, TrainConfig(steps=60, batch_size=16), seed=3,
                          evaluate=lambda p: calls.append(1) or len(calls) / 10, eval_every=30)
        curves.append((result.curve, result.losses))
    assert curves[0] == curves[1]
    assert curves[0][0] == [(30, 0.1), (60, 0.2)]
    assert np.mean(curves[0][1][-10:]) < np.mean(curves[0][1][:10])


def test_every_method_is_well_formed():
    for name, method in METHODS.items():
        assert method.representation in ("slots", "flat", "state")
        assert method.policy in POLICIES
        assert get_method(name) is method
    assert get_method("pocr/sam-liv").weights() == ["liv", "sam_vit_h"]
    assert get_method("pocr/gt-effnet").weights() == []


def _run(out, *extra, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "pocr_bench.cli", "run", "--preset", "smoke", "--out", str(out), "--no-progress", *extra],
        capture_output=True, text=True, timeout=timeout,
    )


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    start = time.perf_counter()
    result = _run(out)
    return out, result, time.perf_counter() - start


def test_smoke_run_end_to_end(smoke_run):
    out, result, seconds = smoke_run
    assert result.returncode == 0, result.stderr
    rows = {json.loads(p.read_text())["method"]: json.loads(p.read_text()) for p in (out / "rows").glob("*.json")}
    assert set(rows) == {"state", "pocr/gt-effnet", "effnet", "scratch", "vima/gt", "pocr/gt-effnet/rnn", "pocr/sam-liv"}
    assert all(rows[m]["status"] == "done" for m in rows if m != "pocr/sam-liv")
    done = rows["pocr/gt-effnet"]
    assert done["status"] == "done" and [s for s, _ in done["curve"]] == [60, 120]
    assert 0 <= done["max_success"] <= 1 and done["max_success"] >= done["final_success"]
    assert "novel_max_success" in done and done["config_hash"] and done["commit"]
    skipped = rows["pocr/sam-liv"]
    assert skipped["status"] == "skipped" and "weights missing" in skipped["reason"] and "model.pt" in skipped["reason"]
    table = (out / "reports" / "results.md").read_text()
    assert "skipped — weights missing" in table and "pocr/gt-effnet" in table
    assert (out / "reports" / "results.csv").is_file() and (out / "manifest.json").is_file()


def test_a_finished_run_is_not_redone(smoke_run):
    out, _, _ = smoke_run
    rows = sorted((out / "rows").glob("*.json"))
    before = {p.name: (p.read_text(), p.stat().st_mtime_ns) for p in rows}
    result = _run(out)
    assert result.returncode == 0, result.stderr
    # Same rows, not rewritten: a finished run is read back, never trained again.
    assert {p.name: (p.read_text(), p.stat().st_mtime_ns) for p in sorted((out / "rows").glob("*.json"))} == before


def test_killed_run_resumes_to_the_same_table(smoke_run, tmp_path):
    import pandas as pd

    out, _, _ = smoke_run
    victim = tmp_path / "killed"
    methods = ["--methods", "pocr/gt-effnet", "effnet", "pocr/sam-liv"]  # a trained, a flat and a skipped row
    process = subprocess.Popen([sys.executable, "-m", "pocr_bench.cli", "run", "--preset", "smoke", "--out", str(victim), "--no-progress", *methods],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    rows = victim / "rows"
    deadline = time.time() + 300
    while time.time() < deadline and not (rows.is_dir() and any(rows.glob("*.json"))):
        time.sleep(0.1)
    os.killpg(process.pid, signal.SIGKILL)  # mid-run: one row written, the others not yet
    process.wait()
    assert 1 <= len(list(rows.glob("*.json"))) < 3
    result = _run(victim, *methods)
    assert result.returncode == 0, result.stderr
    compared = ["task", "method", "seed", "status", "max_success", "final_success", "novel_max_success", "reason", "config_hash"]
    first = pd.read_csv(out / "reports" / "results.csv")
    first = first[first.method.isin(methods[1:])].reset_index(drop=True)[compared]
    resumed = pd.read_csv(victim / "reports" / "results.csv")[compared]
    pd.testing.assert_frame_equal(first, resumed)


def test_bad_run_arguments_are_one_line():
    for args, needle in [(["--preset", "huge"], "--preset"), (["--preset", "smoke", "--methods", "magic"], "unknown method 'magic'"), (["--preset", "smoke", "--tasks", "fly"], "unknown task 'fly'")]:
        result = subprocess.run([sys.executable, "-m", "pocr_bench.cli", "run", *args, "--out", "/tmp/never-written"], capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr, result.stderr


def _row(task, method, seed, success, demos=20, status="done"):
    row = {"task": task, "method": method, "seed": seed, "demos": demos, "status": status, "config_hash": f"{task}{method}{seed}{demos}"}
    if status == "done":
        row |= {"max_success": success, "final_success": success / 2, "curve": [[10, success]], "timings": {"train_eval_s": 1.0}}
    else:
        row["reason"] = "weights missing: /w/liv/model.pt (download it)"
    return row


def test_reports_show_ablations_the_papers_numbers_and_the_demo_curve(tmp_path):
    from pocr_bench.report import write_reports

    rows = [_row("pick_up_cup", m, s, v) for m, v in [("pocr/gt-effnet", 0.5), ("pocr/gt-none", 0.2), ("pocr/gt-effnet/centroid", 0.3), ("scratch", 0.1)] for s in (0, 1)]
    rows += [_row("pick_up_cup", "pocr/gt-effnet", s, 0.1 * n / 10, demos=n) for s in (0, 1) for n in (5, 10)]
    rows += [_row("pick_up_cup", "liv", 0, None, status="skipped")]
    rows[0]["max_success"] = 0.7  # seeds 0.7 and 0.5: mean 60.0, s.e. 10.0
    paths = write_reports(rows, tmp_path, "test", manifest={"sweep_s": 12.0})
    text = paths["markdown"].read_text()
    main = text.split("## Success at the end")[0]
    assert "| pocr/gt-effnet " in main and "60.0 ± 10.0" in main
    assert "pick_up_cup (paper)" in main and "15.9 ± 1.0" in main  # Scratch's published number, labelled
    assert "skipped — weights missing: /w/liv/model.pt" in main
    assert "## Ablation: \"what\" encoder" in text and "## Ablation: slot location" in text
    what = text.split("## Ablation: \"what\" encoder")[1].split("##")[0]
    assert "pocr/gt-none" in what and "pocr/gt-effnet" in what and "scratch" not in what
    assert paths["demos_plot"].stat().st_size > 1000 and "## Success vs number of demos" in text
    assert json.loads(paths["manifest"].read_text())["sweep_s"] == 12.0
    assert "\\begin{tabular}" in paths["latex"].read_text()


def test_ray_executor_gives_the_same_rows_as_local_workers(smoke_run, tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'pocr-bench[ray]'")
    import pandas as pd

    out, _, _ = smoke_run
    methods = ["pocr/gt-effnet", "effnet"]
    result = _run(tmp_path / "ray", "--executor", "ray", "--workers", "2", "--methods", *methods)
    assert result.returncode == 0, result.stderr
    compared = ["task", "method", "seed", "status", "max_success", "final_success", "novel_max_success", "config_hash"]
    local = pd.read_csv(out / "reports" / "results.csv")
    local = local[local.method.isin(methods)].reset_index(drop=True)[compared]
    pd.testing.assert_frame_equal(local, pd.read_csv(tmp_path / "ray" / "reports" / "results.csv")[compared])
    assert json.loads((tmp_path / "ray" / "manifest.json").read_text())["invocations"][-1]["executor"] == "ray"


def test_smoke_rows_attribute_failures_and_record_rollouts(smoke_run, tmp_path):
    out, _, _ = smoke_run
    from pocr_bench.attribution import KINDS

    rows = {json.loads(p.read_text())["method"]: json.loads(p.read_text()) for p in (out / "rows").glob("*.json")}
    for method in ("pocr/gt-effnet", "vima/gt"):
        counts = rows[method]["attribution"]
        failures = round((1 - rows[method]["final_success"]) * rows[method]["config"]["evaluation"]["final_episodes"])
        assert set(counts) == set(KINDS) and sum(counts.values()) == failures
    assert "attribution" not in rows["effnet"]  # a flat feature has no slots to blame
    assert "## Why the slot policies failed" in (out / "reports" / "results.md").read_text()
    result = _run(tmp_path / "rec", "--methods", "pocr/gt-effnet", "--rerun-episodes", "1")
    assert result.returncode == 0, result.stderr
    recorded = sorted((tmp_path / "rec" / "rerun").rglob("*.rrd"))
    assert [p.name for p in recorded] == ["pick_up_cup-seed1000000.rrd", "pick_up_cup_novel_distractors-seed1000000.rrd"]
    from rerun.chunk import RrdReader

    entities = {str(chunk.entity_path).lstrip("/") for chunk in RrdReader(recorded[0]).stream().to_chunks()}
    assert {"camera/rgb", "camera/gt_seg", "slots/0/mask", "policy/action", "policy/expert_action", "robot/ee"} <= entities
