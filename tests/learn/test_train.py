"""The BC loop: action encoding, determinism, and what it refuses to train on."""

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pocr_bench.config import RunConfig, TrainConfig, hashed_dict
from pocr_bench.errors import UsageError
from pocr_bench.learn.policies import Reduce
from pocr_bench.learn.train import (
    LOSS_WINDOW,
    TrainingFrames,
    _check_converging,
    decode_action,
    encode_actions,
    sequences,
    train,
)


def test_action_encoding_round_trips():
    rng = np.random.default_rng(0)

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
            TrainingFrames(inputs, actions),
            RunConfig(train=TrainConfig(steps=60, batch_size=16)),
            seed=3,
            evaluate=lambda p: calls.append(1) or len(calls) / 10,
            every=30,
        )
        curves.append((result.curve, result.losses))
    assert curves[0] == curves[1]
    assert curves[0][0] == [(30, 0.1), (60, 0.2)]
    assert np.mean(curves[0][1][-10:]) < np.mean(curves[0][1][:10])


def test_gradient_clipping_is_off_by_default_and_bounds_each_step_when_set(monkeypatch):
    """Off, a run hashes as before the setting existed (its recorded rows hold); on, no step's
    gradient norm exceeds the bound."""
    rng = np.random.default_rng(1)
    slots = rng.normal(size=(32, 3, 5)).astype(np.float32)
    frames = TrainingFrames(
        {"slots": slots, "proprio": rng.normal(size=(32, 2)).astype(np.float32)},
        np.hstack([slots[:, 0, :3], np.tile([1.0, 0, 0, 0], (32, 1)), slots[:, 1, :1] > 0]),
    )
    plain = RunConfig(train=TrainConfig(steps=20, batch_size=8))
    assert "max_grad_norm" not in hashed_dict(plain)["train"]
    norms = []
    real_step = torch.optim.AdamW.step

    def recording_step(optimiser, *args, **kwargs):
        grads = [p.grad for group in optimiser.param_groups for p in group["params"] if p.grad is not None]
        norms.append(
            float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))
        )
        return real_step(optimiser, *args, **kwargs)

    monkeypatch.setattr(torch.optim.AdamW, "step", recording_step)
    _, unclipped = train("slot_attention", frames, plain, seed=0)
    bound = max(norms) / 4
    norms.clear()
    clipped_config = RunConfig(train=TrainConfig(steps=20, batch_size=8, max_grad_norm=bound))
    _, clipped = train("slot_attention", frames, clipped_config, seed=0)
    assert "max_grad_norm" in hashed_dict(clipped_config)["train"]
    assert max(norms) <= bound * (1 + 1e-5) and clipped.losses != unclipped.losses


def test_training_refuses_what_would_train_a_policy_that_predicts_nan():
    """Frames too small for any mask (no valid slot), a NaN input, a diverging loss: each named in
    one line, where before a rollout failed in an SVD of a NaN rotation."""

    rng = np.random.default_rng(0)
    slots = rng.normal(size=(16, 3, 9)).astype(np.float32)
    slots[..., -1] = 0.0  # not one valid slot
    with pytest.raises(UsageError, match=r"valid slots, and they hold 0: raise data.image_size"):
        Reduce({"slots": slots}, frozen_dim=6, dims=4)
    inputs = {"slots": rng.normal(size=(16, 3, 9)).astype(np.float32)}
    inputs["slots"][2, 1, 0] = np.nan
    actions = np.hstack([np.full((16, 3), 0.5), np.tile([1.0, 0, 0, 0], (16, 1)), np.ones((16, 1))])
    with pytest.raises(UsageError, match=r"slots hold 1 non-finite value\(s\) of 432"):
        train(
            "slot_attention",
            TrainingFrames(inputs, actions),
            RunConfig(train=TrainConfig(steps=2, batch_size=4)),
        )
    with pytest.raises(UsageError, match="not finite from step 3: lower train.learning_rate"):
        _check_converging(torch.tensor([1.0, 0.5, float("nan"), float("inf")]))
    _check_converging(torch.tensor([1.0, 0.5]))


def test_the_loss_curve_is_the_mean_of_each_window_and_changes_no_step():
    rng = np.random.default_rng(1)
    inputs = {
        "slots": rng.normal(size=(64, 4, 6)).astype(np.float32),
        "proprio": np.zeros((64, 2), np.float32),
    }
    actions = np.hstack([rng.uniform(0.3, 0.6, (64, 3)), np.tile([1.0, 0, 0, 0], (64, 1)), np.ones((64, 1))])
    config, frames = (
        RunConfig(train=TrainConfig(steps=2 * LOSS_WINDOW + 7, batch_size=16)),
        TrainingFrames(inputs, actions),
    )
    logged = []
    _, with_curve = train(
        "slot_attention", frames, config, seed=2, on_loss=lambda *point: logged.append(point)
    )
    _, without = train("slot_attention", frames, config, seed=2)
    assert with_curve.losses == without.losses
    windows = [with_curve.losses[i - LOSS_WINDOW : i] for i in (LOSS_WINDOW, 2 * LOSS_WINDOW)]
    assert [step for step, _ in logged] == [LOSS_WINDOW, 2 * LOSS_WINDOW]
    np.testing.assert_allclose([value for _, value in logged], [np.mean(w) for w in windows], rtol=1e-6)


def test_rnn_sequences_follow_demo_augmentation():
    episodes = np.array([0, 0, 0, 0, 1, 1, 1])
    is_keyframe = np.array([False, True, False, True, False, False, True])
    rows = sequences(episodes, is_keyframe)
    # From each non-keyframe start: the start, then the episode's later keyframes.
    assert rows.tolist() == [[0, 1, 3], [2, 3, -1], [4, 6, -1], [5, 6, -1]]
