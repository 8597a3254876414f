"""One behaviour-cloning loop for every method: MSE on the next keyframe, as in the paper.

Targets: position normalised to the workspace, rotation as the first two columns of its matrix
(a continuous representation), and the gripper's open flag, all regressed with MSE. Frozen
representations train from the cache, Scratch and VIMA from the stored frames; every
``evaluation.every`` steps the policy is rolled out on the fixed evaluation seeds and the success rate
is added to the curve.

Deviation from the paper: inputs are standardised with training-set statistics (inside the
policy, see :mod:`pocr_bench.learn.policies`): without it a 1280-d embedding drowns the four
numbers of a bounding box (reports/learning-stack.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ..config import RunConfig
from ..errors import UsageError
from .inputs import keyframes_done, policy_inputs
from .policies import build_policy

# Steps per point of a run's loss curve (pocr_bench/viz/curves.py): the mean loss over each window.
LOSS_WINDOW = 50
WORKSPACE_CENTRE = np.array([0.5, 0.0, 0.2])
WORKSPACE_HALF = np.array([0.35, 0.4, 0.3])


if TYPE_CHECKING:  # a Method names its kind, whose observers and inputs these are
    from .method import Method


def encode_actions(actions: np.ndarray) -> np.ndarray:
    """(N, 8) keyframes (xyz, quat xyzw, gripper) -> (N, 10) regression targets."""
    position = (actions[:, :3] - WORKSPACE_CENTRE) / WORKSPACE_HALF
    matrix = Rotation.from_quat(actions[:, 3:7]).as_matrix()
    rotation = matrix[:, :, :2].transpose(0, 2, 1).reshape(len(actions), 6)
    return np.hstack([position, rotation, actions[:, 7:8]]).astype(np.float32)


def _check_finite(inputs: dict[str, np.ndarray], actions: np.ndarray) -> None:
    """A NaN in the training inputs would train a policy that predicts NaN, found only when a
    rollout turns its rotation into a matrix; it is named here instead."""
    for key, values in {**inputs, "actions": actions}.items():
        values = np.asarray(values)
        if np.issubdtype(values.dtype, np.floating) and not np.isfinite(values).all():
            bad = int((~np.isfinite(values)).sum())
            raise UsageError(
                f"the training inputs' {key} hold {bad} non-finite value(s) of {values.size}: "
                "the frames give the representation nothing to measure (are the images too small "
                "for the objects' masks? raise data.image_size)"
            )


def _check_converging(losses: torch.Tensor) -> None:
    finite = torch.isfinite(losses)
    if not finite.all():
        step = int((~finite).nonzero()[0]) + 1
        raise UsageError(
            f"training diverged: the loss is not finite from step {step}: lower train.learning_rate"
        )


def decode_action(prediction: np.ndarray) -> np.ndarray:
    """(10,) policy output -> (8,) keyframe action; the rotation is orthonormalised (Gram-Schmidt)."""
    position = prediction[:3] * WORKSPACE_HALF + WORKSPACE_CENTRE
    a, b = prediction[3:6], prediction[6:9]
    x = a / max(np.linalg.norm(a), 1e-8)
    b = b - x * np.dot(x, b)
    y = b / max(np.linalg.norm(b), 1e-8)
    quat = Rotation.from_matrix(np.stack([x, y, np.cross(x, y)], axis=1)).as_quat()
    return np.concatenate([position, quat, [1.0 if prediction[9] >= 0.5 else 0.0]]).astype(np.float32)


@dataclass
class TrainResult:
    curve: list[tuple[int, float]] = field(default_factory=list)  # (step, success rate)
    losses: list[float] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def max_success(self) -> float:
        return max((s for _, s in self.curve), default=0.0)

    @property
    def final_success(self) -> float:
        return self.curve[-1][1] if self.curve else 0.0


def sequences(episodes: np.ndarray, is_keyframe: np.ndarray) -> np.ndarray:
    """BC-RNN training sequences as (S, T) frame indices, -1 padded: one from the first frame and
    one from every augmentation frame, each followed by the episode's later keyframe frames (the
    states a rollout stops at), which is demo augmentation applied to histories."""
    rows = []
    for episode in np.unique(episodes):
        frames = np.nonzero(episodes == episode)[0]
        keys = frames[is_keyframe[frames]]
        rows += [[start, *keys[keys > start]] for start in frames if not is_keyframe[start]]
    out = np.full((len(rows), max(map(len, rows))), -1, dtype=np.int64)
    for i, row in enumerate(rows):
        out[i, : len(row)] = row
    return out


@dataclass
class TrainingFrames:
    """A training set: per-frame policy inputs (see :mod:`pocr_bench.learn.inputs`), the next
    keyframe of each, and for recurrent policies each frame's episode and keyframe flag."""

    inputs: dict
    actions: np.ndarray
    episodes: np.ndarray | None = None
    is_keyframe: np.ndarray | None = None

    @classmethod
    def of(
        cls, method: Method, config: RunConfig, demos: list, arrays: dict, count: int, first: int = 0
    ) -> "TrainingFrames":
        """Episodes ``first`` .. ``first + count - 1`` of a demo file (``arrays``: its encoded
        frames) as ``method``'s policy sees them."""
        episode = np.concatenate([np.full(len(d.rgb), i) for i, d in enumerate(demos)])
        keep = (episode >= first) & (episode < first + count)

        def stored(key: str):
            return np.concatenate([getattr(d, key) for d in demos])[keep]

        arrays = {key: value[keep] for key, value in arrays.items() if key != "episode"}
        is_keyframe = stored("is_keyframe")
        done = keyframes_done(episode[keep], is_keyframe)
        inputs = policy_inputs(method, arrays, stored("rgb"), stored("proprio"), done, config.policy.proprio)
        return cls(inputs, stored("actions"), episode[keep], is_keyframe)

    def train(
        self,
        method: Method,
        config: RunConfig,
        seed: int,
        evaluate=None,
        every: int | None = None,
        on_loss=None,
    ):
        """``method``'s policy trained on these frames (see :func:`train`)."""
        return train(
            method.policy,
            self,
            config,
            seed,
            evaluate=evaluate,
            every=every,
            frozen_dim=method.frozen_dim,
            on_loss=on_loss,
        )


def drawn_frames(rows: torch.Tensor, recurrent: bool) -> torch.Tensor:
    """The frames of a batch of index rows: a recurrent policy's whole histories (padding, -1,
    read as frame 0 and masked out of the loss), or each row's one frame."""
    return rows.clamp(min=0) if recurrent else rows[:, 0]


def keyframe_loss(prediction: torch.Tensor, target: torch.Tensor, rows: torch.Tensor, recurrent: bool):
    """Mean squared error to the next keyframe; for a recurrent policy, over the steps each drawn
    history has, so the padding of shorter histories does not count."""
    error = (prediction - target).pow(2).mean(-1)
    if not recurrent:
        return error.mean()
    present = (rows >= 0).float()
    return (error * present).sum() / present.sum()


def train(
    policy_kind: str,
    frames: TrainingFrames,
    config: RunConfig,
    seed: int = 0,
    *,
    evaluate=None,
    every: int | None = None,
    frozen_dim: int = 0,
    on_loss=None,
) -> tuple[torch.nn.Module, TrainResult]:
    """Fit a ``policy_kind`` policy on ``frames`` as ``config`` says (its ``train`` settings, the
    ``policy``'s shape, ``what.pca_dims``, ``compute.device``) -> next keyframe.

    Inputs and targets are moved to the device once; every batch is drawn there by a seeded
    generator, so a step costs only the model. ``evaluate(policy) -> success rate`` is called
    every ``every`` steps (default ``evaluation.every``) and at the end. ``frozen_dim``: how many
    leading input columns are a frozen embedding (see :func:`pocr_bench.learn.policies.build_policy`).
    ``on_loss(step, mean loss)`` is called every :data:`LOSS_WINDOW` steps, with the mean over
    them (a training curve; it reads the loss, and changes nothing of the training).
    """
    inputs, actions, settings, device = frames.inputs, frames.actions, config.train, config.compute.device
    _check_finite(inputs, actions)
    torch.manual_seed(seed)
    policy = build_policy(policy_kind, inputs, config.policy, frozen_dim, config.what.pca_dims).to(device)
    optimiser = torch.optim.AdamW(parameter_groups(policy, settings.weight_decay), lr=settings.learning_rate)
    tensors, y, index = _on_device(policy, frames, device)
    generator = torch.Generator(device=device).manual_seed(seed)
    batch_size = min(settings.batch_size, len(index))
    every = every or config.evaluation.every
    result = TrainResult()
    losses = torch.zeros(settings.steps, device=device)
    start = time.perf_counter()
    policy.train()
    for step in range(1, settings.steps + 1):
        rows = index[torch.randint(len(index), (batch_size,), device=device, generator=generator)]
        drawn = drawn_frames(rows, policy.recurrent)
        batch = {key: values[drawn] for key, values in tensors.items()}
        loss = keyframe_loss(policy.predict_pixels(batch), y[drawn], rows, policy.recurrent)
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        if settings.max_grad_norm:
            torch.nn.utils.clip_grad_norm_(policy.parameters(), settings.max_grad_norm)
        optimiser.step()
        losses[step - 1] = loss.detach()
        if on_loss is not None and step % LOSS_WINDOW == 0:
            on_loss(step, float(losses[step - LOSS_WINDOW : step].mean()))
        if evaluate is not None and (step % every == 0 or step == settings.steps):
            _check_converging(losses[:step])
            policy.eval()
            result.curve.append((step, float(evaluate(policy))))
            policy.train()
    _check_converging(losses)
    policy.eval()
    result.losses = losses.cpu().tolist()
    result.seconds = time.perf_counter() - start
    return policy, result


def _on_device(policy, frames: TrainingFrames, device: str):
    """The inputs (as the policy's pixels want them), the encoded targets, and the rows a batch is
    drawn from (a frame each, or a recurrent policy's sequences), moved to ``device`` once."""
    tensors = policy.pixels(
        {
            key: torch.from_numpy(np.ascontiguousarray(values)).to(device)
            for key, values in frames.inputs.items()
        }
    )
    y = torch.from_numpy(encode_actions(np.asarray(frames.actions, dtype=np.float64))).to(device)
    rows = sequences(frames.episodes, frames.is_keyframe) if policy.recurrent else np.arange(len(y))[:, None]
    return tensors, y, torch.from_numpy(rows).to(device)


def parameter_groups(policy: torch.nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay for every parameter but the convolutions' (Scratch's and VIMA's image CNNs):
    they have no normalisation layers, so decay shrinks their activations layer by layer
    (measured in reports/learning-stack.md)."""
    convolutions = {id(p) for m in policy.modules() if isinstance(m, torch.nn.Conv2d) for p in m.parameters()}
    parameters = list(policy.parameters())
    return [
        {"params": [p for p in parameters if id(p) not in convolutions], "weight_decay": weight_decay},
        {"params": [p for p in parameters if id(p) in convolutions], "weight_decay": 0.0},
    ]


def validation_loss(
    policy, inputs: dict[str, np.ndarray], actions: np.ndarray, device: str = "cpu"
) -> dict[str, float]:
    """A feed-forward policy's errors on held-out frames: the MSE of its targets and, per part of
    the keyframe, the position error (m), the rotation error (rad) and the gripper error rate."""
    with torch.no_grad():
        batch = {key: torch.from_numpy(np.ascontiguousarray(v)).to(device) for key, v in inputs.items()}
        predicted = policy(batch).cpu().numpy()
    target = encode_actions(np.asarray(actions, dtype=np.float64))
    decoded = np.stack([decode_action(p) for p in predicted])
    angle = (Rotation.from_quat(decoded[:, 3:7]) * Rotation.from_quat(actions[:, 3:7]).inv()).magnitude()
    return {
        "mse": float(((predicted - target) ** 2).mean()),
        "position_m": float(np.linalg.norm(decoded[:, :3] - actions[:, :3], axis=1).mean()),
        "rotation_rad": float(angle.mean()),
        "gripper_error": float((decoded[:, 7] != actions[:, 7]).mean()),
    }
