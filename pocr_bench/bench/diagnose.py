"""``pocr-bench diagnose``: is the learner or the representation the bottleneck?

Trains one method on a demo file's first demos exactly as a run does, holds the last demos out,
and reports what a success rate alone hides:

- training vs held-out loss through training (over-fitting shows as a gap that grows);
- held-out errors per keyframe (position in m, rotation in rad, gripper flips), grouped by how
  many keyframes the frame's episode had reached;
- rollouts: success and the first predicted keyframe's distance from the expert's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .. import make_env
from ..config import RunConfig
from ..demos.expert import expert_rollout
from ..demos.keyframes import check_keyframe_rule, check_task_digest
from ..demos.reader import read_demos
from ..errors import UsageError
from ..learn.evaluate import evaluate, evaluation_seeds
from ..learn.train import TrainingFrames, validation_loss
from ..sim.geometry import angle_between
from ..task.spec import generalisation_variant
from .methods import get_method
from .run import keyframe_budget, with_keyframe_budget


def per_keyframe_errors(policy, frames, device: str = "cpu") -> list[dict]:
    """Held-out errors grouped by the keyframes reached so far (the proprio's last entry)."""
    reached = frames.inputs["proprio"][:, -1].astype(int)
    out = []
    for count in np.unique(reached):
        rows = reached == count
        errors = validation_loss(
            policy, {k: v[rows] for k, v in frames.inputs.items()}, frames.actions[rows], device
        )
        out.append(
            {"keyframes_reached": int(count), "frames": int(rows.sum())}
            | {k: round(v, 5) for k, v in errors.items()}
        )
    return out


def diagnose(
    data: str | Path,
    method_name: str,
    config: RunConfig,
    seed: int = 0,
    held_out: int = 10,
    rollouts: int = 20,
    checkpoints: int = 4,
    cache: str | Path | None = None,
    weights_dir=None,
) -> dict:
    """Train ``method_name`` on up to ``config.data.demos`` demos of ``data`` (never the last
    ``held_out``), and measure it; returns the report as a dict."""
    method = get_method(method_name)
    if method.recurrent:
        raise UsageError(
            "diagnose trains feed-forward policies; BC-RNN's held-out loss needs histories (pick a method without /rnn)"
        )
    torch.set_num_threads(config.compute.threads)
    split = _HeldOut(data, method, config, held_out, cache, weights_dir)
    curve, every = [], max(1, config.train.steps // checkpoints)

    def checkpoint(policy):
        curve.append({"step": min((len(curve) + 1) * every, config.train.steps)} | split.losses(policy))
        return 0.0

    policy, result = split.training.train(method, config, seed, checkpoint, every)
    device = config.compute.device
    report = {
        "task": split.task,
        "method": method.name,
        "seed": seed,
        "train_demos": split.count,
        "held_out_demos": held_out,
        "config": config.to_dict(),
        "loss_curve": curve,
        "held_out": {
            k: round(v, 5)
            for k, v in validation_loss(
                policy, split.validation.inputs, split.validation.actions, device
            ).items()
        },
        "held_out_per_keyframe": per_keyframe_errors(policy, split.validation, device),
        "train_seconds": round(result.seconds, 1),
    }
    if rollouts:
        report |= _rollouts(split, policy, config, rollouts)
    return report


class _HeldOut:
    """A demo file encoded for ``method``, split into its first demos (training) and its last
    ``held_out`` (validation)."""

    def __init__(self, data, method, config: RunConfig, held_out: int, cache, weights_dir):
        read = read_demos(data)
        attrs, demos = read
        check_keyframe_rule(attrs, data)
        check_task_digest(attrs, data, attrs["task"])
        if len(demos) <= held_out:
            raise UsageError(
                f"{data} holds {len(demos)} demos; --held-out {held_out} leaves none to train on"
            )
        self.task, self.image_size, self.demos = attrs["task"], int(attrs["image_size"]), demos
        if self.image_size != config.data.image_size:
            raise UsageError(
                f"{data} holds {self.image_size}-pixel frames, but the configuration's data.image_size is "
                f"{config.data.image_size}: add --set data.image_size={self.image_size}"
            )
        self.count = min(config.data.demos, len(demos) - held_out)
        self.device = config.compute.device
        cache = Path(cache) if cache else Path(data).parent / "cache"
        arrays, self.observer = method.kind.encode_demos(
            method, config, self.task, Path(data), read, cache, weights_dir
        )
        self.training = TrainingFrames.of(method, config, demos, arrays, self.count)
        self.validation = TrainingFrames.of(
            method, config, demos, arrays, held_out, first=len(demos) - held_out
        )

    def losses(self, policy) -> dict:
        """The policy's MSE on the training and the held-out frames."""
        return {
            f"{name}_mse": round(
                validation_loss(policy, frames.inputs, frames.actions, self.device)["mse"], 6
            )
            for name, frames in (("train", self.training), ("held_out", self.validation))
        }


def _rollouts(split: _HeldOut, policy, config: RunConfig, rollouts: int) -> dict:
    """Rollouts on the task and its generalisation variant, each failure beside the expert's."""
    variant = generalisation_variant(split.task)
    report = {}
    for name in [split.task] + ([variant] if variant else []):
        task = with_keyframe_budget(name, keyframe_budget(split.demos[: split.count]))
        lanes = min(config.evaluation.parallel_episodes, rollouts)
        envs = [make_env(task, image_size=split.image_size) for _ in range(lanes)]
        try:
            seeds = evaluation_seeds(rollouts)
            outcome = evaluate(envs, policy, split.observer, seeds)
            failures = [
                failure_against_expert(envs[0], seed, actions)
                for seed, actions, success in zip(seeds, outcome.actions, outcome.successes)
                if not success
            ]
        finally:
            for env in envs:
                env.close()
        report[f"rollouts/{name}"] = {
            "success": outcome.success_rate,
            "episodes": rollouts,
            "first_keyframe_error_m": round(float(np.mean(outcome.first_keyframe_errors)), 4),
            "expert_success_on_failed_seeds": sum(f["expert_success"] for f in failures),
            "failures": failures,
        }
    return report


def failure_against_expert(env, seed: int, actions: list[np.ndarray]) -> dict:
    """A failed rollout beside the expert's episode on the same seed, keyframe by keyframe: how
    far each of the policy's keyframes was from the pose the expert reached at that step (cm,
    degrees, gripper), and whether the expert succeeded. A policy close to the expert that still
    fails points at the task's tolerance rather than at the learner (this found the two task
    mends in the README's "Learning stack")."""
    reached, expert_success = expert_rollout(env, seed)
    steps = [
        {
            "step": step,
            "position_cm": round(100 * float(np.linalg.norm(action[:3] - pose[:3])), 2),
            "rotation_deg": round(float(np.degrees(angle_between(action[3:7], pose[3:7]))), 2),
            "gripper_agrees": bool((action[7] >= 0.5) == (pose[7] >= 0.5)),
        }
        for step, (action, pose) in enumerate(zip(actions, reached))
    ]
    return {"seed": seed, "expert_success": expert_success, "steps": steps}
