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

from pocr_bench.methods import METHODS, get_method
from pocr_bench.policies import ACTION_DIM, build_policy
from pocr_bench.train import TrainConfig, decode_action, encode_actions, train


@pytest.mark.parametrize("kind,shape", [("slot_mlp", (10, 37)), ("slot_attention", (10, 37)), ("flat_mlp", (1280,))])
def test_policy_shapes(kind, shape):
    policy = build_policy(kind, shape)
    out = policy(torch.randn(5, *shape), torch.randn(5, 8))
    assert out.shape == (5, ACTION_DIM)


def test_self_attention_policy_ignores_slot_order():
    torch.manual_seed(0)
    policy = build_policy("slot_attention", (6, 12)).eval()
    slots, proprio = torch.randn(3, 6, 12), torch.randn(3, 8)
    shuffled = slots[:, torch.randperm(6)]
    torch.testing.assert_close(policy(slots, proprio), policy(shuffled, proprio), atol=1e-5, rtol=1e-5)
    mlp = build_policy("slot_mlp", (6, 12)).eval()
    assert not torch.allclose(mlp(slots, proprio), mlp(shuffled, proprio))  # the MLP does see order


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
    inputs = rng.normal(size=(64, 4, 6)).astype(np.float32)
    proprio = rng.normal(size=(64, 8)).astype(np.float32)
    actions = np.hstack([0.5 + 0.1 * inputs[:, 0, :3], np.tile([1.0, 0, 0, 0], (64, 1)), (inputs[:, 1, :1] > 0)])
    curves = []
    for _ in range(2):
        calls = []
        _, result = train("slot_attention", inputs, proprio, actions, TrainConfig(steps=60, batch_size=16, eval_every=30, seed=3), lambda p: calls.append(1) or len(calls) / 10)
        curves.append((result.curve, result.losses))
    assert curves[0] == curves[1]
    assert curves[0][0] == [(30, 0.1), (60, 0.2)]
    assert np.mean(curves[0][1][-10:]) < np.mean(curves[0][1][:10])


def test_every_method_is_well_formed():
    for name, method in METHODS.items():
        assert method.representation in ("slots", "flat")
        assert method.policy in ("slot_mlp", "slot_attention", "flat_mlp")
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
    assert set(rows) == {"pocr/gt-effnet", "effnet", "pocr/sam-liv"}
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
    process = subprocess.Popen([sys.executable, "-m", "pocr_bench.cli", "run", "--preset", "smoke", "--out", str(victim), "--no-progress"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    rows = victim / "rows"
    deadline = time.time() + 300
    while time.time() < deadline and not (rows.is_dir() and any(rows.glob("*.json"))):
        time.sleep(0.1)
    os.killpg(process.pid, signal.SIGKILL)  # mid-run: one row written, the others not yet
    process.wait()
    assert 1 <= len(list(rows.glob("*.json"))) < 3
    result = _run(victim)
    assert result.returncode == 0, result.stderr
    compared = ["task", "method", "seed", "status", "max_success", "final_success", "novel_max_success", "reason", "config_hash"]
    first = pd.read_csv(out / "reports" / "results.csv")[compared]
    resumed = pd.read_csv(victim / "reports" / "results.csv")[compared]
    pd.testing.assert_frame_equal(first, resumed)


def test_bad_run_arguments_are_one_line():
    for args, needle in [(["--preset", "huge"], "--preset"), (["--preset", "smoke", "--methods", "magic"], "unknown method 'magic'"), (["--preset", "smoke", "--tasks", "fly"], "unknown task 'fly'")]:
        result = subprocess.run([sys.executable, "-m", "pocr_bench.cli", "run", *args, "--out", "/tmp/never-written"], capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr, result.stderr
