"""Policies, the BC loop and the runner."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from pocr_bench.bench.config import PolicyConfig, TrainConfig
from pocr_bench.bench.methods import METHODS, get_method
from pocr_bench.errors import UsageError
from pocr_bench.learn.policies import ACTION_DIM, POLICIES, build_policy
from pocr_bench.learn.train import decode_action, encode_actions, sequences, train

from .runs import run_smoke, smoke_command, start_smoke_run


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
    "slot_mlp": ("slots",),
    "slot_attention": ("slots",),
    "flat_mlp": ("features",),
    "scratch_flat": ("rgb",),
    "scratch_slots": ("slots", "rgb", "masks"),
    "vima": ("slots", "crops"),
    "rnn": ("slots",),
}


def _only(examples, kind):
    return {k: examples[k] for k in ("proprio", *NEEDS[kind])}


def _batch(examples, kind):
    return {k: torch.from_numpy(v) for k, v in _only(examples, kind).items()}


@pytest.mark.parametrize("kind", POLICIES.names())
def test_policy_shapes(kind):
    examples = _examples()
    policy = build_policy(kind, _only(examples, kind), PolicyConfig(scratch_image_size=32))
    batch = _batch(examples, kind)
    if policy.recurrent:  # (B, T, ...) in, (B, T, 10) out
        batch = {k: v[None].expand(2, *v.shape) for k, v in batch.items()}
        assert policy(batch).shape == (2, 6, ACTION_DIM)
    else:
        assert policy(batch).shape == (6, ACTION_DIM)
    actions, _ = policy.act({k: v[:1] for k, v in _batch(examples, kind).items()})
    assert actions.shape == (1, ACTION_DIM)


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
    stepped, state = [], None
    for t in range(6):
        actions, state = policy.act({k: v[:, t] for k, v in batch.items()}, state)
        stepped.append(actions)
    torch.testing.assert_close(whole, torch.cat(stepped), atol=1e-5, rtol=1e-5)
    first, _ = policy.act({k: v[:, 0] for k, v in batch.items()})  # no state: an episode's start
    assert torch.allclose(first, whole[:1], atol=1e-5)
    assert not torch.allclose(policy.act({k: v[:, 0] for k, v in batch.items()}, state)[0], first, atol=1e-3)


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
    from pocr_bench.bench.methods import get_method
    from pocr_bench.learn.inputs import keyframes_done, policy_inputs

    episodes = np.array([0, 0, 0, 1, 1])
    done = keyframes_done(episodes, np.array([False, True, True, False, True]))
    assert done.tolist() == [0, 1, 2, 0, 1]  # a rollout's step counter at the same states
    proprio = np.arange(40, dtype=np.float32).reshape(5, 8)
    inputs = policy_inputs(get_method("effnet"), {"features": np.zeros((5, 3))}, None, proprio, done)
    # By default the finger opening and the count, as ARM gives: the end-effector pose is left out.
    assert inputs["proprio"].tolist() == [[7, 0], [15, 1], [23, 2], [31, 0], [39, 1]]
    with_pose = policy_inputs(
        get_method("effnet"), {"features": np.zeros((5, 3))}, None, proprio, done, "pose+gripper"
    )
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
    actions = np.hstack(
        [rng.uniform((0.3, -0.3, 0.0), (0.7, 0.3, 0.4), (20, 3)), quats, rng.integers(0, 2, (20, 1))]
    )
    for action, target in zip(actions, encode_actions(actions)):
        decoded = decode_action(target)
        np.testing.assert_allclose(decoded[:3], action[:3], atol=1e-5)
        assert abs(abs(np.dot(decoded[3:7], action[3:7])) - 1) < 1e-5
        assert decoded[7] == action[7]


def test_training_is_deterministic_and_learns():
    rng = np.random.default_rng(0)
    slots = rng.normal(size=(64, 4, 6)).astype(np.float32)
    inputs = {"slots": slots, "proprio": rng.normal(size=(64, 2)).astype(np.float32)}
    actions = np.hstack(
        [0.5 + 0.1 * slots[:, 0, :3], np.tile([1.0, 0, 0, 0], (64, 1)), (slots[:, 1, :1] > 0)]
    )
    curves = []
    for _ in range(2):
        calls = []
        _, result = train(
            "slot_attention",
            inputs,
            actions,
            TrainConfig(steps=60, batch_size=16),
            seed=3,
            evaluate=lambda p: calls.append(1) or len(calls) / 10,
            eval_every=30,
        )
        curves.append((result.curve, result.losses))
    assert curves[0] == curves[1]
    assert curves[0][0] == [(30, 0.1), (60, 0.2)]
    assert np.mean(curves[0][1][-10:]) < np.mean(curves[0][1][:10])


def test_training_refuses_what_would_train_a_policy_that_predicts_nan():
    """Frames too small for any mask (no valid slot), a NaN input, a diverging loss: each named in
    one line, where before a rollout failed in an SVD of a NaN rotation."""
    import torch

    from pocr_bench.learn.policies import Reduce
    from pocr_bench.learn.train import _check_converging

    rng = np.random.default_rng(0)
    slots = rng.normal(size=(16, 3, 9)).astype(np.float32)
    slots[..., -1] = 0.0  # not one valid slot
    with pytest.raises(UsageError, match=r"valid slots, and they hold 0: raise data.image_size"):
        Reduce({"slots": slots}, frozen_dim=6, dims=4)
    inputs = {"slots": rng.normal(size=(16, 3, 9)).astype(np.float32)}
    inputs["slots"][2, 1, 0] = np.nan
    actions = np.hstack([np.full((16, 3), 0.5), np.tile([1.0, 0, 0, 0], (16, 1)), np.ones((16, 1))])
    with pytest.raises(UsageError, match=r"slots hold 1 non-finite value\(s\) of 432"):
        train("slot_attention", inputs, actions, TrainConfig(steps=2, batch_size=4), seed=0)
    with pytest.raises(UsageError, match="not finite from step 3: lower train.learning_rate"):
        _check_converging(torch.tensor([1.0, 0.5, float("nan"), float("inf")]))
    _check_converging(torch.tensor([1.0, 0.5]))


def test_every_method_is_well_formed():
    for name, method in METHODS.items():
        assert method.representation in ("slots", "flat", "state")
        assert method.policy in POLICIES
        assert get_method(name) is method
    from pocr_bench.where.sam import SamConfig

    # The SAM checkpoint a method asks for is the one its segmenter loads.
    assert get_method("pocr/sam-liv").weights() == ["liv", SamConfig().weights_name]
    assert get_method("pocr/gt-effnet").weights() == []


_run = run_smoke


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    start = time.perf_counter()
    result = _run(out, "--workers", "2")
    return out, result, time.perf_counter() - start


RESULT_FIELDS = (
    "status",
    "max_success",
    "final_success",
    "final_rollouts",
    "novel_final_rollouts",
    "final_loss",
    "curve",
    "config_hash",
    "frames",
)


def _rows_of(out) -> dict:
    rows = (json.loads(p.read_text()) for p in (out / "rows").glob("*.json"))
    return {
        (r["task"], r["method"], r["seed"], r["demos"]): {k: r.get(k) for k in RESULT_FIELDS} for r in rows
    }


def test_one_worker_gives_the_rows_of_two(smoke_run, tmp_path):
    out, result, _ = smoke_run
    assert result.returncode == 0, result.stderr
    methods = [
        "state",
        "pocr/gt-effnet/rnn",
        "effnet",
    ]  # the recurrent row differed between worker modes before threads were fixed
    single = _run(tmp_path / "one", "--workers", "1", "--methods", *methods)
    assert single.returncode == 0, single.stderr
    two = {key: row for key, row in _rows_of(out).items() if key[1] in methods}
    assert _rows_of(tmp_path / "one") == two and len(two) == 3


def test_rollouts_side_by_side_give_the_rows_of_one_after_another(smoke_run, tmp_path):
    out, result, _ = smoke_run
    assert result.returncode == 0, result.stderr
    side = _run(tmp_path / "side", "--methods", "state", "--set", "evaluation.parallel_episodes=2")
    assert side.returncode == 0, side.stderr
    [row] = [json.loads(p.read_text()) for p in (tmp_path / "side" / "rows").glob("*.json")]
    alone = json.loads((out / "rows" / "pick_up_cup__state__seed0__demos4.json").read_text())
    assert row["config_hash"] != alone["config_hash"]  # the setting is hashed
    # Everything the run measured is the same, to the bit (what differs: where, when and how it ran).
    made_here = {"config", "config_hash", "versions", "commit", "timings", "recordings"}
    assert {k: v for k, v in row.items() if k not in made_here} == {
        k: v for k, v in alone.items() if k not in made_here
    }
    assert len(row["final_rollouts"]) == len(row["novel_final_rollouts"]) == 2


def test_a_damaged_row_is_redone_with_a_warning(smoke_run, tmp_path):
    import shutil

    out, _, _ = smoke_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    damaged = copy / "rows" / "pick_up_cup__effnet__seed0__demos4.json"
    damaged.write_text('{"task": "pick_up')  # a write cut short
    (copy / "manifest.json").write_text("{")
    result = _run(copy, "--workers", "1")
    assert result.returncode == 0, result.stderr
    assert f"{damaged} is damaged" in result.stderr and "manifest.json was damaged" in result.stderr
    assert _rows_of(copy) == _rows_of(out)
    assert len(json.loads((copy / "manifest.json").read_text())["invocations"]) == 1  # rebuilt
    assert list(copy.glob("manifest.json.damaged-*"))  # the damaged one set aside, not lost


def test_a_skipped_row_is_retried_once_its_weights_appear(tmp_path):
    from pocr_bench.bench.sweep import PRESETS, Job, config_hash, finished_row, row_path
    from pocr_bench.what import weights

    preset, method = PRESETS["smoke"], get_method("liv")
    job = Job("pick_up_cup", "liv", 0, preset.config.data.demos)
    path = row_path(tmp_path, job)
    path.parent.mkdir(parents=True)
    path.write_text(
        json.dumps(
            {"status": "skipped", "config_hash": config_hash(preset.config, job), "reason": "weights missing"}
        )
    )
    assert (
        finished_row(path, config_hash(preset.config, job), method, tmp_path / "weights")["status"]
        == "skipped"
    )
    for file in weights.paths("liv", tmp_path / "weights"):
        file.parent.mkdir(parents=True, exist_ok=True)
        file.write_bytes(b"now present")
    assert finished_row(path, config_hash(preset.config, job), method, tmp_path / "weights") is None


def test_an_optional_side_file_is_not_required(tmp_path):
    from pocr_bench.bench.sweep import missing_weights
    from pocr_bench.what import weights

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


def test_a_reused_demo_file_must_match_the_configuration(tmp_path):
    from pocr_bench.bench.sweep import PRESETS, Job, check_demo_file
    from pocr_bench.errors import UsageError

    preset = PRESETS["smoke"]
    job = Job("pick_up_cup", "effnet", 0, 4)
    from pocr_bench.demos.keyframes import KEYFRAME_RULE
    from pocr_bench.task.spec import task_digest

    good = {
        "task": "pick_up_cup",
        "seed": 0,
        "image_size": 128,
        "keyframe_rule": KEYFRAME_RULE,
        "task_digest": task_digest("pick_up_cup"),
    }
    check_demo_file(good, 4, tmp_path / "d.h5", preset, job)
    # Demos of the task before an edit of its file (or of a file that recorded no digest) are
    # refused: the run's hash names the task as it is now, so old demos would train it silently.
    edited = tmp_path / "tasks" / "pick_up_cup.toml"
    edited.parent.mkdir()
    edited.write_text(
        (Path(__file__).parent.parent / "tasks" / "pick_up_cup.toml")
        .read_text()
        .replace("max_keyframes", "max_keyframes = 9\n#", 1)
    )
    assert task_digest(edited) != good["task_digest"]
    for attrs in (
        good | {"task_digest": task_digest(edited)},
        {k: v for k, v in good.items() if k != "task_digest"},
    ):
        with pytest.raises(
            UsageError, match="collected from .*version of task 'pick_up_cup'.*collect the demos again"
        ):
            check_demo_file(attrs, 4, tmp_path / "d.h5", preset, job)
    older = {k: v for k, v in good.items() if k != "keyframe_rule"}  # collected before the rule
    with pytest.raises(UsageError, match="keyframes found by the rule None.*delete the file"):
        check_demo_file(older, 4, tmp_path / "d.h5", preset, job)
    for attrs, count, needle in [
        (good, 1, "holds 1 demos, but this run trains on 4"),
        (good | {"seed": 3}, 4, "seed = 3"),
        (good | {"image_size": 64}, 4, "image_size = 64"),
        (good | {"task": "close_box"}, 4, "task = 'close_box'"),
    ]:
        with pytest.raises(UsageError, match="delete the file") as error:
            check_demo_file(attrs, count, tmp_path / "d.h5", preset, job)
        assert needle in str(error.value)


def test_a_refused_demo_file_is_refused_before_anything_is_written(tmp_path):
    from pocr_bench.demos.dataset import collect

    out = tmp_path / "run"
    collect("pick_up_cup", 1, seed=5, out_dir=out / "demos", image_size=32, progress=False)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    result = _run(out, "--methods", "state", "--tasks", "pick_up_cup")
    assert result.returncode == 2, result.stderr
    (line,) = [line for line in result.stderr.splitlines() if not line.startswith("pybullet build time")]
    assert "holds seed = 5, but this run needs 0" in line and "delete the file" in line
    assert not (out / "manifest.json").exists() and not (out / "rows").exists()
    assert sorted(p.relative_to(out) for p in out.rglob("*") if p.name != ".lock") == before


def test_smoke_run_end_to_end(smoke_run):
    out, result, seconds = smoke_run
    assert result.returncode == 0, result.stderr
    rows = {
        json.loads(p.read_text())["method"]: json.loads(p.read_text()) for p in (out / "rows").glob("*.json")
    }
    assert set(rows) == {
        "state",
        "pocr/gt-effnet",
        "effnet",
        "scratch",
        "vima/gt",
        "pocr/gt-effnet/rnn",
        "pocr/sam-liv",
    }
    assert all(rows[m]["status"] == "done" for m in rows if m != "pocr/sam-liv")
    done = rows["pocr/gt-effnet"]
    assert done["status"] == "done" and [s for s, _ in done["curve"]] == [60, 120]
    assert 0 <= done["max_success"] <= 1 and done["max_success"] >= done["final_success"]
    assert "novel_max_success" in done and done["config_hash"] and done["commit"]
    skipped = rows["pocr/sam-liv"]
    assert (
        skipped["status"] == "skipped"
        and "weights missing" in skipped["reason"]
        and "model.pt" in skipped["reason"]
    )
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
    assert {
        p.name: (p.read_text(), p.stat().st_mtime_ns) for p in sorted((out / "rows").glob("*.json"))
    } == before


@pytest.mark.parametrize("rows_before_kill", [0, 1, 2])
def test_killed_run_resumes_to_the_same_rows(smoke_run, tmp_path, rows_before_kill):
    out, _, _ = smoke_run
    victim = tmp_path / "killed"
    methods = [
        "--methods",
        "pocr/gt-effnet",
        "effnet",
        "state",
        "pocr/sam-liv",
    ]  # trained slot, flat, state and skipped rows
    process = subprocess.Popen(
        smoke_command(victim, "--workers", "2", *methods),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    rows = victim / "rows"
    deadline = time.time() + 300
    # 0: during demo collection; 1, 2: with that many rows written
    ready = (
        (lambda: (victim / "demos").is_dir())
        if rows_before_kill == 0
        else (lambda: rows.is_dir() and len(list(rows.glob("*.json"))) >= rows_before_kill)
    )
    while time.time() < deadline and not ready() and process.poll() is None:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert len(list(rows.glob("*.json")) if rows.is_dir() else []) < 4
    result = _run(victim, "--workers", "2", *methods)
    assert result.returncode == 0, result.stderr
    expected = {key: row for key, row in _rows_of(out).items() if key[1] in methods[1:]}
    assert _rows_of(victim) == expected and len(expected) == 4
    # The killed invocation stays on record, unfinished; the one that resumed it says what it did.
    killed, resumed = json.loads((victim / "manifest.json").read_text())["invocations"]
    assert killed["finished"] is None and killed["to_run"] == 4 and killed["ran"] is None
    assert resumed["finished"] is not None and resumed["ran"] + resumed["read_back"] == 4


def test_bad_run_arguments_are_one_line():
    for args, needle in [
        (["--preset", "huge"], "--preset"),
        (["--preset", "smoke", "--methods", "magic"], "unknown method 'magic'"),
        (["--preset", "smoke", "--tasks", "fly"], "unknown task 'fly'"),
    ]:
        result = subprocess.run(
            [sys.executable, "-m", "pocr_bench.cli", "run", *args, "--out", "/tmp/never-written"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr, (
            result.stderr
        )


def _row(task, method, seed, success, demos=20, status="done"):
    row = {
        "task": task,
        "method": method,
        "seed": seed,
        "demos": demos,
        "status": status,
        "config_hash": f"{task}{method}{seed}{demos}",
    }
    if status == "done":
        final = [1] * round(10 * success / 2) + [0] * (
            10 - round(10 * success / 2)
        )  # 10 rollouts at half the maximum
        row |= {
            "max_success": success,
            "final_success": success / 2,
            "final_rollouts": final,
            "curve": [[10, success]],
            "timings": {"train_eval_s": 1.0},
        }
    else:
        row["reason"] = "weights missing: /w/liv/model.pt (download it)"
    return row


def test_reports_show_ablations_the_papers_numbers_and_the_demo_curve(tmp_path):
    from pocr_bench.bench.report import write_reports

    rows = [
        _row("pick_up_cup", m, s, v)
        for m, v in [
            ("pocr/gt-effnet", 0.5),
            ("pocr/gt-none", 0.2),
            ("pocr/gt-effnet/centroid", 0.3),
            ("scratch", 0.1),
        ]
        for s in (0, 1)
    ]
    rows += [_row("pick_up_cup", "pocr/gt-effnet", s, 0.1 * n / 10, demos=n) for s in (0, 1) for n in (5, 10)]
    rows += [_row("pick_up_cup", "liv", 0, None, status="skipped")]
    rows[0]["max_success"] = 0.7  # seeds 0.7 and 0.5: mean 60.0, s.e. 10.0
    rows[0]["final_rollouts"] = [1] * 4 + [0] * 6  # seeds 4/10 and 2/10 at the end: mean 30.0, s.e. 10.0
    paths = write_reports(rows, tmp_path, "test", manifest={"sweep_s": 12.0})
    text = paths["markdown"].read_text()
    headline, main = (
        text.split("## The maximum during training")[0],
        text.split("## The maximum during training")[1].split("##")[0],
    )
    # The headline: final rollouts, mean ± s.e. over seeds with the bootstrap CI.
    assert "| pocr/gt-effnet " in headline and "30.0 ± 10.0 [" in headline
    assert "mean ± s.e. over 2 seeds [" in headline
    # In Table II's shape: the task under its family, the mean over the tasks, the paper's number
    # in parentheses in the cell of a row it reports (Scratch), and none where it has no row.
    assert "multi-object: pick_up_cup" in headline and "mean over 1" not in headline  # one task: no mean
    (scratch,) = [line for line in headline.splitlines() if line.startswith("| scratch ")]
    assert "(15.9)" in scratch
    (pocr,) = [line for line in headline.splitlines() if line.startswith("| pocr/gt-effnet ")]
    assert "(" not in pocr.replace("(paper", "")
    assert "| pocr/gt-effnet " in main and "60.0 ± 10.0" in main
    assert "pick_up_cup (paper)" in main and "15.9 ± 1.0" in main  # Scratch's published number, labelled
    assert "skipped — weights missing: /w/liv/model.pt" in headline
    assert (
        '## Ablation: "what" encoder (gt masks, bbox, slot_mlp)' in text
        and "## Ablation: slot location" in text
    )
    what = text.split('## Ablation: "what" encoder')[1].split("##")[0]
    assert "pocr/gt-none" in what and "pocr/gt-effnet" in what and "scratch" not in what
    assert paths["demos_plot"].stat().st_size > 1000 and "## Success vs number of demos" in text
    assert json.loads(paths["manifest"].read_text())["sweep_s"] == 12.0
    assert text.count("tested with paired differences: [claims.md](claims.md)") == 1
    assert "\\begin{tabular}" in paths["latex"].read_text()


def test_the_headline_has_the_mean_over_the_tasks_with_the_paper_s_over_the_same_tasks():
    from pocr_bench.bench.report import markdown, results_frame, table_ii

    rows = [
        _row(t, m, s, v)
        for t, v in [("pick_up_cup", 0.5), ("close_box", 0.9)]
        for m in ("scratch", "effnet")
        for s in (0, 1)
    ]
    rows += [_row("put_rubbish_in_bin", "effnet", 0, 0.1)]
    text = markdown(table_ii(results_frame(rows)))
    header = text.splitlines()[0]
    # The families in the paper's order, then the mean.
    assert (
        header.index("multi-object: pick_up_cup")
        < header.index("articulated: close_box")
        < header.index("mean over 3 tasks")
    )
    (scratch,) = [line for line in text.splitlines() if line.startswith("| scratch ")]
    # Scratch has 2 of the 3 tasks: its mean says so, and the paper's mean is over the same tasks
    # only where the paper has them all (it has all three: (15.9 + 2.7 + 86.7) / 3 = 35.1).
    assert "(2 of 3 tasks) (35.1)" in scratch
    (effnet,) = [line for line in text.splitlines() if line.startswith("| effnet ")]
    assert "(" not in effnet.split("|")[4]  # no paper row for the embedded flat encoder


def _needs_a_private_ray_cluster():
    from pocr_bench.bench.loopback import why_unavailable

    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'pocr-bench[ray]'")
    reason = why_unavailable()
    if reason:
        pytest.skip(f"a private Ray cluster needs a loopback-only namespace: {reason}")


def test_ray_executor_gives_the_same_rows_as_local_workers(smoke_run, tmp_path):
    _needs_a_private_ray_cluster()
    import pandas as pd

    out, _, _ = smoke_run
    methods = ["pocr/gt-effnet", "effnet"]
    result = _run(tmp_path / "ray", "--executor", "ray", "--workers", "2", "--methods", *methods)
    assert result.returncode == 0, result.stderr
    compared = [
        "task",
        "method",
        "seed",
        "status",
        "max_success",
        "final_success",
        "novel_max_success",
        "config_hash",
    ]
    local = pd.read_csv(out / "reports" / "results.csv")
    local = local[local.method.isin(methods)].reset_index(drop=True)[compared]
    pd.testing.assert_frame_equal(local, pd.read_csv(tmp_path / "ray" / "reports" / "results.csv")[compared])
    assert (
        json.loads((tmp_path / "ray" / "manifest.json").read_text())["invocations"][-1]["executor"] == "ray"
    )


def test_smoke_rows_attribute_failures_and_record_rollouts(smoke_run, tmp_path):
    out, _, _ = smoke_run
    from pocr_bench.learn.attribution import KINDS

    rows = {
        json.loads(p.read_text())["method"]: json.loads(p.read_text()) for p in (out / "rows").glob("*.json")
    }
    for method in ("pocr/gt-effnet", "vima/gt"):
        counts = rows[method]["attribution"]
        failures = round(
            (1 - rows[method]["final_success"]) * rows[method]["config"]["evaluation"]["final_episodes"]
        )
        assert set(counts) == set(KINDS) and sum(counts.values()) == failures
    assert "attribution" not in rows["effnet"]  # a flat feature has no slots to blame
    assert "## Why the slot policies failed" in (out / "reports" / "results.md").read_text()
    result = _run(tmp_path / "rec", "--methods", "pocr/gt-effnet", "--rerun-episodes", "1")
    assert result.returncode == 0, result.stderr
    recorded = sorted((tmp_path / "rec" / "rerun").rglob("*.rrd"))
    assert [p.name for p in recorded] == [
        "pick_up_cup-seed1000000.rrd",
        "pick_up_cup_novel_distractors-seed1000000.rrd",
    ]
    from rerun.chunk import RrdReader

    entities = {str(chunk.entity_path).lstrip("/") for chunk in RrdReader(recorded[0]).stream().to_chunks()}
    assert {
        "camera/rgb",
        "camera/gt_seg",
        "slots/0/mask",
        "policy/action",
        "policy/expert_action",
        "robot/ee",
    } <= entities


def test_frozen_embeddings_are_reduced_by_a_fixed_pca_fitted_on_valid_slots():
    rng = np.random.default_rng(0)
    n, k, d = 40, 3, 16
    embeddings = rng.normal(size=(n, k, d)) * np.r_[10.0, 5.0, np.full(d - 2, 0.1)]  # two dominant directions
    slots = np.concatenate([embeddings, rng.uniform(size=(n, k, 4)), np.ones((n, k, 1))], axis=-1).astype(
        np.float32
    )
    slots[:, 2] = 0  # an empty slot never fits the projection
    examples = {"slots": slots, "proprio": rng.normal(size=(n, 2)).astype(np.float32)}
    policy = build_policy("slot_mlp", examples, frozen_dim=d, pca_dims=2)
    reduced = policy.reduce({"slots": torch.from_numpy(slots)})["slots"]
    assert reduced.shape == (n, k, 2 + 4 + 1)
    torch.testing.assert_close(
        reduced[..., 2:], torch.from_numpy(slots[..., d:])
    )  # location and valid flag untouched
    basis = policy.reduce.basis.numpy()
    assert abs(basis[0, 0]) > 0.99 and abs(basis[1, 1]) > 0.99  # the two large directions, largest first
    again = build_policy("slot_mlp", examples, frozen_dim=d, pca_dims=2)
    assert torch.equal(
        again.reduce.basis, policy.reduce.basis
    )  # signs fixed: the same examples, the same projection
    assert policy.head[0].in_features == k * 7 + 2
    whole = build_policy("slot_mlp", examples, frozen_dim=d, pca_dims=0)
    assert whole.head[0].in_features == k * (d + 5) + 2
    state = build_policy(
        "flat_mlp", {"features": slots[:, 0], "proprio": examples["proprio"]}, frozen_dim=0, pca_dims=4
    )
    assert state.head[0].in_features == d + 5 + 2  # nothing frozen (the state ceiling): nothing reduced


def test_state_features_are_positions_and_the_randomised_headings():
    from scipy.spatial.transform import Rotation

    from pocr_bench.learn.inputs import randomised_headings, state_features
    from pocr_bench.task.spec import load_task

    yaw = np.array([0.3, -1.0])
    quats = Rotation.from_euler("z", yaw[:, None]).as_quat()
    poses = np.stack(
        [np.concatenate([[0.5, 0.1, 0.02], quats[0]]), np.concatenate([[0.4, -0.1, 0.0], quats[1]])]
    )[None]
    features = state_features(poses, (True, False))
    np.testing.assert_allclose(
        features[0], [0.5, 0.1, 0.02, np.cos(0.3), np.sin(0.3), 0.4, -0.1, 0.0], atol=1e-6
    )
    assert randomised_headings(load_task("pick_up_cup")) == (False, False)
    assert randomised_headings(load_task("close_box")) == (True,)
    assert get_method("state").weights() == [] and get_method("state").frozen_dim == 0
    assert get_method("pocr/gt-effnet").frozen_dim == 1280 and get_method("pocr/gt-none").frozen_dim == 0


def _children(pid: int) -> list[int]:
    path = f"/proc/{pid}/task/{pid}/children"
    return [int(c) for c in open(path).read().split()] if os.path.exists(path) else []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (killed, not yet reaped by init) counts as gone
    return open(f"/proc/{pid}/stat").read().split(")")[-1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signals and /proc are Linux's")
def test_workers_die_with_a_killed_runner(tmp_path):
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "run",
            "--preset",
            "smoke",
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
            "--workers",
            "2",
            "--methods",
            "pocr/gt-effnet",
            "effnet",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 300
    while time.time() < deadline and len(_children(process.pid)) < 2 and process.poll() is None:
        time.sleep(0.1)
    workers = _children(process.pid)
    assert len(workers) >= 2, "the pool never started"
    process.kill()  # SIGKILL to the runner alone, not its process group
    process.wait()
    deadline = time.time() + 5  # well before a job could finish and let an orphan exit on its own
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    assert not any(_alive(w) for w in workers)


def test_stale_staging_files_are_removed_at_the_next_start(tmp_path):
    from pocr_bench.demos.dataset import collect
    from pocr_bench.io import remove_stale_staging

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".close_box.h5.tmp-{dead.pid}"
    live = tmp_path / f".close_box.h5.tmp-{os.getpid()}"
    stale.write_bytes(b"half a file")
    live.write_bytes(b"another collection, still running")
    assert remove_stale_staging(tmp_path, "close_box.h5") == [stale] and live.exists()
    live.unlink()
    stale.write_bytes(b"half a file")
    collect("close_box", 1, seed=0, out_dir=tmp_path, image_size=32, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["close_box.h5"]


def test_a_terminated_collection_cleans_up(tmp_path):
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "collect",
            "--task",
            "close_box",
            "--num-demos",
            "50",
            "--out",
            str(tmp_path),
            "--no-progress",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".close_box.h5.tmp-*")):
        time.sleep(0.05)
    process.terminate()
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143 and "terminated" in stderr
    assert list(tmp_path.iterdir()) == []


def test_a_terminated_runner_stops_its_workers_at_once(tmp_path):
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "run",
            "--preset",
            "smoke",
            "--out",
            str(tmp_path / "run"),
            "--no-progress",
            "--workers",
            "2",
            "--methods",
            "pocr/gt-effnet",
            "effnet",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 300
    while time.time() < deadline and len(_children(process.pid)) < 2 and process.poll() is None:
        time.sleep(0.1)
    workers = _children(process.pid)
    process.terminate()
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143 and "terminated" in stderr, stderr
    assert not any(_alive(w) for w in workers)  # stopped, not left to finish their runs
    assert not list((tmp_path / "run").rglob(".*.tmp-*"))  # no staging file left behind


def test_terminated_workers_remove_the_recordings_they_were_writing(tmp_path):
    """SIGTERM while local workers record rollouts: each worker unwinds its run, so no staging
    recording is left (before, the workers died at once and left ``.<name>.rrd.tmp-PID``)."""
    out = tmp_path / "run"
    process = subprocess.Popen(
        [sys.executable, "-m", "pocr_bench.cli", "run", "--preset", "smoke", "--out", str(out)]
        + ["--no-progress", "--workers", "2", "--methods", "state", "pocr/gt-none", "--rerun-episodes", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 400  # until a worker is writing a recording
    while time.time() < deadline and process.poll() is None and not list(out.rglob(".*.rrd.tmp-*")):
        time.sleep(0.05)
    assert process.poll() is None, process.stderr.read()
    process.terminate()
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143 and stderr.strip().splitlines()[-1] == "pocr-bench: terminated", stderr
    assert "Traceback" not in stderr
    assert not list(out.rglob(".*.tmp-*"))


def test_a_terminated_ray_sweep_stops_with_the_runner_s_one_line(tmp_path):
    """Ray replaces the SIGTERM handler as it starts; the runner puts its own back, so a Ray sweep
    stops as a local one does (one line, 143), not with Ray's stack dump and SIGABRT."""
    _needs_a_private_ray_cluster()
    process = start_smoke_run(tmp_path / "run", "--workers", "1", "--methods", "state", "--executor", "ray")
    psutil = pytest.importorskip("psutil", reason="Ray installs psutil")

    def running_a_run() -> bool:  # a Ray worker names itself after the function it runs
        try:
            return any(
                c.name() == "ray::_worker" for c in psutil.Process(process.pid).children(recursive=True)
            )
        except psutil.Error:
            return False

    deadline = time.time() + 300  # until the cluster has started and runs the job
    while time.time() < deadline and process.poll() is None and not running_a_run():
        time.sleep(0.2)
    process.terminate()
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143 and stderr.strip().splitlines()[-1] == "pocr-bench: terminated", stderr


def test_rollouts_get_as_many_keyframes_as_the_demos_reached():
    from types import SimpleNamespace

    from pocr_bench.bench.sweep import keyframe_budget, with_keyframe_budget

    demos = [SimpleNamespace(is_keyframe=np.array([False, True] * n)) for n in (7, 9, 8)]
    assert keyframe_budget(demos) == 10  # the longest demo: 9 keyframes reached, then the last one
    assert with_keyframe_budget("put_rubbish_in_bin", 10).max_keyframes == 10  # the task file allows 7
    assert with_keyframe_budget("pick_up_cup", 4).max_keyframes == 6  # never lowered


def test_report_only_writes_the_tables_of_the_finished_runs(smoke_run, tmp_path):
    import shutil

    out, _, _ = smoke_run
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    before = sorted(p.name for p in (copy / "rows").glob("*.json"))
    result = _run(copy, "--methods", "state", "effnet", "pocr/gt-none", "--report-only")  # gt-none never ran
    assert result.returncode == 0, result.stderr
    assert "1 of 3 runs are not finished" in result.stderr
    assert sorted(p.name for p in (copy / "rows").glob("*.json")) == before  # nothing ran
    table = (copy / "reports" / "results.md").read_text()
    assert "| state " in table and "| effnet " in table and "pocr/gt-none" not in table
    empty = _run(tmp_path / "empty", "--report-only")
    assert empty.returncode == 2 and "holds no finished rows" in empty.stderr
    # The same runs under another setting, compared claim by claim beside this run's.
    variant = tmp_path / "variant"
    (variant / "rows").mkdir(parents=True)
    for path in (copy / "rows").glob("*effnet*.json"):
        row = json.loads(path.read_text())
        row["config"]["what"]["pca_dims"] = 16
        (variant / "rows" / path.name).write_text(json.dumps(row))
    compared = _run(copy, "--report-only", "--sensitivity", str(variant))
    assert compared.returncode == 0, compared.stderr
    assert "what.pca_dims = 16 (4 in this run)" in (copy / "reports" / "claims.md").read_text()
    bad = _run(copy, "--report-only", "--sensitivity", str(tmp_path / "empty"))
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "no result rows in" in bad.stderr


def test_diagnose_reports_held_out_losses_per_keyframe_and_rollouts(smoke_run, tmp_path):
    from pocr_bench.bench.config import with_overrides
    from pocr_bench.bench.sweep import PRESETS
    from pocr_bench.errors import UsageError
    from pocr_bench.learn.diagnose import diagnose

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
    # A file whose keyframes another rule found (an older collection) is refused, not trained on.
    import shutil

    import h5py

    older = tmp_path / "older.h5"
    shutil.copy(out / "demos" / "pick_up_cup.h5", older)
    with h5py.File(older, "r+") as f:
        del f["data"].attrs["keyframe_rule"]
    with pytest.raises(UsageError, match="keyframes found by the rule None.*collect the demos again"):
        diagnose(older, "state", config, held_out=1, rollouts=0, cache=tmp_path)


@pytest.mark.parametrize("kind", ["scratch_flat", "vima"])
def test_pixels_prepared_once_for_a_training_set_give_each_batch_s_prediction_bit_for_bit(kind):
    """The BC loop converts and resizes a pixel policy's images once for the whole training set;
    a batch drawn from that gives exactly what converting the batch's own images gives."""
    from pocr_bench.bench.config import PolicyConfig
    from pocr_bench.learn.policies import build_policy

    rng = np.random.default_rng(0)
    examples = {"proprio": rng.normal(size=(12, 2)).astype(np.float32)}
    if kind == "scratch_flat":
        examples["rgb"] = rng.integers(0, 256, (12, 128, 128, 3), dtype=np.uint8)
    else:
        examples["crops"] = rng.integers(0, 256, (12, 3, 32, 32, 3), dtype=np.uint8)
        examples["crops"][:, 2] = 0  # an empty slot
        examples["slots"] = rng.normal(size=(12, 3, 5)).astype(np.float32)
    torch.manual_seed(0)
    policy = build_policy(kind, examples, PolicyConfig(scratch_image_size=64, scratch_width=8))
    tensors = {k: torch.from_numpy(v) for k, v in examples.items()}
    prepared = policy.pixels(tensors)
    rows = torch.tensor([7, 2, 2, 11])
    with torch.no_grad():
        once = policy.predict_pixels({k: v[rows] for k, v in prepared.items()})
        per_batch = policy({k: v[rows] for k, v in tensors.items()})
    assert torch.equal(once, per_batch)


def test_a_second_run_on_a_folder_in_use_is_refused_naming_the_first(tmp_path):
    from pocr_bench.bench.sweep import hold_run_folder

    out = tmp_path / "out"
    with hold_run_folder(out):
        second = _run(out, "--methods", "state")
        assert second.returncode == 2 and second.stderr.count("\n") == 1
        assert f"another run (pid {os.getpid()}) is working in {out}" in second.stderr
        assert sorted(p.name for p in out.iterdir()) == [".lock"]  # the refused run wrote nothing
        # Reading the tables of a run under way is not working in it.
        report = _run(out, "--methods", "state", "--report-only")
        assert "another run" not in report.stderr and "holds no finished rows" in report.stderr
    with hold_run_folder(out):  # released when its holder is done with it
        pass
    # Bad input is refused before the folder is touched.
    fresh = tmp_path / "fresh"
    refused = _run(fresh, "--methods", "nonsense")
    assert refused.returncode == 2 and not fresh.exists()


def test_the_expert_s_own_reached_poses_are_no_distance_from_the_expert():
    import pocr_bench
    from pocr_bench.demos.expert import expert_rollout
    from pocr_bench.learn.diagnose import failure_against_expert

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


def test_rows_from_a_file_of_malformed_rows_is_one_line(tmp_path):
    for name, rows, needle in (
        ("not-rows.json", [1, "x"], "row 0 is not a JSON object"),
        (
            "stripped.json",
            [{"task": "close_box", "method": "state", "seed": 0, "demos": 4, "status": "done"}],
            "row 0 lacks",
        ),
    ):
        path = tmp_path / name
        path.write_text(json.dumps(rows))
        result = _run(
            tmp_path / "run", "--methods", "state", "--tasks", "close_box", "--rows-from", str(path)
        )
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr, (
            result.stderr
        )
    assert not (tmp_path / "run" / "rows").exists()
