"""One rollout loop for every method: observe, represent, act, until success or the keyframe limit.

Each step the policy sees the current observation through the same representation as in
training (for slot methods: the task's fitted screening and reference slots, binding online).
Evaluation seeds are fixed and shared by all methods. Every failed rollout of a slot method is
attributed to the segmenter, the binding or the policy (:mod:`pocr_bench.learn.attribution`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from .inputs import policy_inputs
from .train import decode_action

EVAL_SEED_BASE = 1_000_000  # disjoint from collection seeds (S * 100000 + j for S < 10)


def evaluation_seeds(count: int) -> list[int]:
    return [EVAL_SEED_BASE + i for i in range(count)]


class Observer:
    """Turns an observation into a method's policy input (a batch of one).

    Slot methods go through the task's fitted where + what pipeline with binding carried from
    step to step; flat methods through their frozen encoder; Scratch sees the raw frame; the
    ``state`` ceiling reads the poses of ``state_task``'s objects (the training task's, so
    distractors added by a variant stay unseen) from the simulator.
    """

    def __init__(
        self, method, representation=None, encoder=None, proprio_kind: str = "gripper", state_task=None
    ):
        from .inputs import randomised_headings

        self.method, self.representation, self.encoder = method, representation, encoder
        self.proprio_kind, self.state_task = proprio_kind, state_task
        self.headings = randomised_headings(state_task) if state_task is not None else ()
        self.last_frame = None  # the where pipeline's decisions for the latest observation

    def new_episode(self):
        if self.representation is not None:
            self.representation.new_episode()

    def __call__(self, obs, keyframes_done: int, env=None) -> dict[str, np.ndarray]:
        rgb = obs["rgb"][None]
        if self.method.representation == "state":
            from .inputs import state_features

            poses = np.stack(
                [np.concatenate(env.get_object_pose(name)) for name in self.state_task.object_names]
            )
            arrays = {"features": state_features(poses[None], self.headings)}
        elif self.method.representation == "slots":
            slots = self.representation.step(obs["rgb"], obs["seg"])
            self.last_frame = slots.pop("frame")
            arrays = {key: value[None] for key, value in slots.items()}
        elif self.encoder is not None:
            arrays = {"features": self.encoder.encode(rgb).numpy()}
        else:
            arrays = {}
        return policy_inputs(
            self.method, arrays, rgb, obs["proprio"][None], np.array([keyframes_done]), self.proprio_kind
        )


@dataclass
class Evaluation:
    """The rollouts of one evaluation: success per seed, and why each failed slot rollout failed."""

    successes: list[bool] = field(default_factory=list)
    first_keyframe_errors: list[float] = field(
        default_factory=list
    )  # m, the first predicted keyframe vs the expert's
    attributions: list = field(default_factory=list)  # an Attribution per failed rollout of a slot method
    recordings: list[str] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return sum(self.successes) / len(self.successes) if self.successes else 0.0

    def attribution_counts(self) -> dict[str, int]:
        from .attribution import KINDS

        return {kind: sum(a.kind == kind for a in self.attributions) for kind in KINDS}


@dataclass(frozen=True)
class SlotTruth:
    """What failure attribution and the recordings know of a slot method: its slot count, each
    reference slot's ground-truth object, and the ids of the task-relevant objects."""

    num_slots: int
    slot_objects: np.ndarray
    relevant_ids: list[int]

    @classmethod
    def of(cls, env, observer: Observer) -> "SlotTruth":
        from .attribution import reference_slot_objects, same_objects_in, task_relevant_objects

        representation = observer.representation
        pipeline = representation.pipeline
        relevant = set(task_relevant_objects(env.task))
        # The reference frame is a training demo's: its ids are the training task's, not this env's.
        reference = reference_slot_objects(
            pipeline.reference_masks, pipeline.reference_seg, pipeline.num_slots
        )
        return cls(
            pipeline.num_slots,
            same_objects_in(reference, representation.objects, env.objects),
            [i for i, name in env.objects.items() if name in relevant],
        )


@torch.no_grad()
def evaluate(
    env,
    policy,
    observer: Observer,
    seeds: list[int],
    record_dir: Path | None = None,
    record_episodes: int = 0,
) -> Evaluation:
    """Roll the policy out once per seed; the first ``record_episodes`` rollouts are written as
    rerun recordings into ``record_dir`` (see :mod:`pocr_bench.viz`)."""
    from .attribution import attribute_failure

    truth = SlotTruth.of(env, observer) if observer.method.representation == "slots" else None
    result = Evaluation()
    for episode, seed in enumerate(seeds):
        recorder = None
        if record_dir is not None and episode < record_episodes:
            from ..viz.recorders import RolloutRecorder

            path = record_dir / f"{env.task.name}-seed{seed}.rrd"
            recorder = (
                RolloutRecorder(path, env.objects, truth.num_slots, truth.slot_objects)
                if truth
                else RolloutRecorder(path, env.objects, 0)
            )
        try:
            success, seen = _rollout(env, policy, observer, seed, truth, recorder)
        except BaseException:
            if recorder is not None:
                recorder.discard()  # no half-written recording
            raise
        result.successes.append(success)
        result.first_keyframe_errors.append(
            float(np.linalg.norm(seen["actions"][0][:3] - seen["expert"][0][:3]))
        )
        attribution = None
        if truth is not None and not success:
            attribution = attribute_failure(seen["errors"], env.objects, seen["actions"], seen["expert"])
            result.attributions.append(attribution)
        if recorder is not None:
            result.recordings.append(str(recorder.finish(success, attribution)))
    return result


def _rollout(
    env, policy, observer: Observer, seed: int, truth: SlotTruth | None = None, recorder=None
) -> tuple[bool, dict[str, list]]:
    """One episode; returns success and what the policy saw and did at every step (with
    ``truth``, a slot method's: the slot errors of every step, classified once)."""
    from ..demos.expert import expert_actions
    from ..where.metrics import slot_errors

    obs, info = env.reset(seed=seed)
    observer.new_episode()
    policy.reset()
    # The expert's action exists for the first state only: after that the states differ.
    seen = {"errors": [], "actions": [], "expert": [expert_actions(env)[0]]}
    device = next(policy.buffers()).device  # inputs go where the policy is
    for step in range(env.task.max_keyframes):
        inputs = {
            key: torch.from_numpy(np.ascontiguousarray(value)).to(device)
            for key, value in observer(obs, step, env).items()
        }
        action = decode_action(policy.act(inputs).cpu().numpy()[0])
        frame = observer.last_frame if observer.method.representation == "slots" else None
        errors = (
            slot_errors(obs["seg"], frame.binding.masks, truth.slot_objects, truth.relevant_ids)
            if truth is not None
            else None
        )
        if errors is not None:
            seen["errors"].append(errors)
        seen["actions"].append(action)
        if recorder is not None:
            poses = {name: np.concatenate(env.get_object_pose(name)) for name in env.task.object_names}
            expert = seen["expert"][step] if step < len(seen["expert"]) else None
            recorder.log_step(
                step, env.sim_steps / env.backend.sim_hz, obs, frame, action, expert, poses, errors
            )
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return bool(info["success"]), seen
