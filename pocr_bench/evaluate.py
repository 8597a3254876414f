"""One rollout loop for every method: observe, represent, act, until success or the keyframe limit.

Each step the policy sees the current observation through the same representation as in
training (for slot methods: the task's fitted screening and reference slots, binding online).
Evaluation seeds are fixed and shared by all methods. Every failed rollout of a slot method is
attributed to the segmenter, the binding or the policy (:mod:`pocr_bench.attribution`).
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
    step to step; flat methods through their frozen encoder; Scratch sees the raw frame.
    """

    def __init__(self, method, representation=None, encoder=None):
        self.method, self.representation, self.encoder = method, representation, encoder
        self.last_frame = None  # the where pipeline's decisions for the latest observation

    def new_episode(self):
        if self.representation is not None:
            self.representation.new_episode()

    def __call__(self, obs, keyframes_done: int) -> dict[str, np.ndarray]:
        rgb = obs["rgb"][None]
        if self.method.representation == "slots":
            slots = self.representation.step(obs["rgb"], obs["seg"])
            self.last_frame = slots.pop("frame")
            arrays = {key: value[None] for key, value in slots.items()}
        elif self.encoder is not None:
            arrays = {"features": self.encoder.encode(rgb).numpy()}
        else:
            arrays = {}
        return policy_inputs(self.method, arrays, rgb, obs["proprio"][None], np.array([keyframes_done]))


@dataclass
class Evaluation:
    """The rollouts of one evaluation: success per seed, and why each failed slot rollout failed."""

    successes: list[bool] = field(default_factory=list)
    attributions: list = field(default_factory=list)   # an Attribution per failed rollout of a slot method
    recordings: list[str] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return sum(self.successes) / len(self.successes) if self.successes else 0.0

    def attribution_counts(self) -> dict[str, int]:
        from .attribution import KINDS

        return {kind: sum(a.kind == kind for a in self.attributions) for kind in KINDS}


class _Attributor:
    """What failure attribution and the recordings need to know of a slot method's rollout."""

    def __init__(self, env, observer: Observer):
        from .attribution import reference_slot_objects, task_relevant_objects

        pipeline = observer.representation.pipeline
        self.slot_objects = reference_slot_objects(pipeline.reference_masks, pipeline.reference_seg, pipeline.num_slots)
        relevant = set(task_relevant_objects(env.task))
        self.relevant_ids = [i for i, name in env.objects.items() if name in relevant]


@torch.no_grad()
def evaluate(env, policy, observer: Observer, seeds: list[int], record_dir: Path | None = None, record_episodes: int = 0) -> Evaluation:
    """Roll the policy out once per seed; the first ``record_episodes`` rollouts are written as
    rerun recordings into ``record_dir`` (see :mod:`pocr_bench.viz`)."""
    from .attribution import attribute_failure
    from .demos.expert import expert_actions

    slots = observer.method.representation == "slots"
    attributor = _Attributor(env, observer) if slots else None
    result = Evaluation()
    for episode, seed in enumerate(seeds):
        obs, info = env.reset(seed=seed)
        observer.new_episode()
        policy.reset()
        # The expert's action exists for the first state only: after that the states differ.
        expert = [expert_actions(env)[0]]
        recorder = None
        if record_dir is not None and episode < record_episodes:
            from .viz.recorders import RolloutRecorder

            recorder = RolloutRecorder(record_dir / f"{env.task.name}-seed{seed}.rrd", env.objects, observer.representation.pipeline.num_slots if slots else 0,
                                       attributor.slot_objects if slots else None, attributor.relevant_ids if slots else None)
        segs, masks, actions = [], [], []
        for step in range(env.task.max_keyframes):
            inputs = {key: torch.from_numpy(np.ascontiguousarray(value)) for key, value in observer(obs, step).items()}
            action = decode_action(policy.act(inputs).numpy()[0])
            frame = observer.last_frame if slots else None
            if slots:
                segs.append(obs["seg"])
                masks.append(frame.binding.masks)
            actions.append(action)
            if recorder is not None:
                poses = {name: np.concatenate(env.get_object_pose(name)) for name in env.task.object_names}
                recorder.log_step(step, env.sim_steps / env.backend.sim_hz, obs, frame, action, expert[step] if step < len(expert) else None, poses)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        success = bool(info["success"])
        result.successes.append(success)
        attribution = None
        if slots and not success:
            attribution = attribute_failure(segs, masks, attributor.slot_objects, attributor.relevant_ids, env.objects, actions, expert)
            result.attributions.append(attribution)
        if recorder is not None:
            result.recordings.append(str(recorder.finish(success, attribution)))
    return result

