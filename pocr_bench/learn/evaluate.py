"""One rollout loop for every method: observe, represent, act, until success or the keyframe limit.

Each step the policy sees the current observation through the same representation as in
training (for slot methods: the task's fitted screening and reference slots, binding online).
Evaluation seeds are fixed and shared by all methods. Every failed rollout of a slot method is
attributed to the segmenter, the binding or the policy (:mod:`pocr_bench.learn.attribution`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..demos.expert import expert_actions
from ..seeds import EVAL_SEED_BASE, SEED_STRIDE
from ..where.metrics import slot_errors
from .attribution import (
    KINDS,
    attribute_failure,
    reference_slot_objects,
    same_objects_in,
    task_relevant_objects,
)
from .observers import Observer
from .train import decode_action


def evaluation_seeds(count: int) -> list[int]:
    """The fixed evaluation seeds, shared by all methods: a block no collection uses."""
    if not 0 <= count <= SEED_STRIDE:
        raise ValueError(f"{count} evaluation episodes: at most {SEED_STRIDE} have seeds of their own")
    return [EVAL_SEED_BASE + i for i in range(count)]


@dataclass
class Evaluation:
    """The rollouts of one evaluation: success per seed, and why each failed slot rollout failed."""

    successes: list[bool] = field(default_factory=list)
    first_keyframe_errors: list[float] = field(
        default_factory=list
    )  # m, the first predicted keyframe vs the expert's
    attributions: list = field(default_factory=list)  # an Attribution per failed rollout of a slot method
    recordings: list[str] = field(default_factory=list)
    actions: list[list[np.ndarray]] = field(default_factory=list)  # every rollout's keyframe actions

    @property
    def success_rate(self) -> float:
        return sum(self.successes) / len(self.successes) if self.successes else 0.0

    def attribution_counts(self) -> dict[str, int]:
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


@dataclass(frozen=True)
class FinishedRollout:
    """What an evaluation keeps of one ended rollout."""

    success: bool
    first_keyframe_error: float  # m, its first keyframe against the expert's
    attribution: object | None  # why a failed slot rollout failed (an Attribution)
    recording: str | None  # its recording, finished with the outcome it shows
    actions: list[np.ndarray]  # its keyframe actions


@dataclass
class _Episode:
    """One rollout under way: its latest observation, and what it carries from step to step."""

    index: int  # its seed's place among the evaluation's seeds
    obs: dict
    seen: dict  # the policy's actions, the expert's first action, each step's slot errors
    recorder: object | None
    binding: object | None = None  # the where pipeline's binding of the previous frame
    policy_state: object | None = None  # a recurrent policy's memory
    step: int = 0
    success: bool = False


@torch.no_grad()
def evaluate(
    envs: list,
    policy,
    observer: Observer,
    seeds: list[int],
    recorders=None,
    intervention=None,
) -> Evaluation:
    """Roll the policy out once per seed, as many episodes at a time as there are ``envs`` (all
    of one task): they step side by side, their observations are encoded together, and an env
    whose episode ends takes the next seed.

    Each episode's actions depend on its seed only, except through the encoders' sums (the
    segmenter's dense features and the slot or frame embeddings): a batch of another size may
    round them differently (hence ``evaluation.parallel_episodes`` in a run's configuration).
    With one env the episodes run one after another.

    ``recorders(env, index, seed, truth)`` gives the recorder of the rollout of ``seeds[index]``
    (a :class:`~pocr_bench.viz.recorders.RolloutRecorder`, or None to record nothing), ``truth``
    being the method's :class:`SlotTruth` (None without slots); see
    :func:`~pocr_bench.viz.recorders.rollout_recorders`.

    ``intervention`` (:class:`pocr_bench.learn.replay.Intervention`, one env only): from its step
    on, one part of each rollout is replaced by its oracle, everything else as it was.
    """
    if intervention is not None and len(envs) != 1:
        raise ValueError("an intervention replays episodes one at a time: give one env")
    truth = SlotTruth.of(envs[0], observer) if observer.method.kind.has_slots else None
    device = next(policy.buffers()).device  # inputs go where the policy is
    queue = list(enumerate(seeds))[::-1]
    outcomes: dict[int, FinishedRollout] = {}  # by the index of its seed
    running: dict[int, _Episode] = {}  # env index -> its episode
    # A policy that reads no frame is rolled out without rendering one, unless it is recorded.
    frames_before = [env.observes_frames for env in envs]
    try:
        for env in envs:
            env.observes_frames = observer.method.kind.reads_frames or recorders is not None
        while queue or running:
            for lane in range(len(envs)):
                if lane not in running and queue:
                    running[lane] = _start(envs[lane], *queue.pop(), recorders, truth)
            outcomes |= _step_episodes(envs, running, policy, observer, truth, device, intervention)
    except BaseException:
        for episode in running.values():
            if episode.recorder is not None:
                episode.recorder.discard()  # no half-written recording
        raise
    finally:
        for env, before in zip(envs, frames_before):
            env.observes_frames = before
    result = Evaluation()
    for index in range(len(seeds)):  # in seed order, however the episodes interleaved
        rollout = outcomes[index]
        result.successes.append(rollout.success)
        result.actions.append(rollout.actions)
        result.first_keyframe_errors.append(rollout.first_keyframe_error)
        if rollout.attribution is not None:
            result.attributions.append(rollout.attribution)
        if rollout.recording is not None:
            result.recordings.append(rollout.recording)
    return result


def _step_episodes(
    envs, running: dict, policy, observer, truth, device, intervention
) -> dict[int, FinishedRollout]:
    """One step of every running episode, observed together, each acting on its own row of the
    inputs. An episode that ends leaves ``running``; returns the outcomes of those that ended, by
    their seed's index (see :func:`_finish`)."""
    lanes = sorted(running)
    episodes = [running[lane] for lane in lanes]
    oracle = intervention.oracle_at(episodes[0].step) if intervention is not None else None
    observed = [e.obs for e in episodes], [e.step for e in episodes], [envs[lane] for lane in lanes]
    inputs, frames = observer(*observed, [e.binding for e in episodes], oracle)
    ended = {}
    for row, (lane, episode, frame) in enumerate(zip(lanes, episodes, frames)):
        mine = {
            key: torch.from_numpy(np.ascontiguousarray(value[row : row + 1])).to(device)
            for key, value in inputs.items()
        }
        actions, episode.policy_state = policy.act(mine, episode.policy_state)
        action = decode_action(actions.cpu().numpy()[0])
        if intervention is not None:
            action = intervention.action_at(episode.step, envs[lane], action)
        if _advance(envs[lane], episode, action, frame, truth):
            ended[episode.index] = _finish(episode, envs[lane], truth)
            del running[lane]
    return ended


def _start(env, index: int, seed: int, recorders, truth: SlotTruth | None) -> _Episode:
    obs, _ = env.reset(seed=seed)
    # The expert's action exists for the first state only: after that the states differ.
    seen = {"errors": [], "actions": [], "expert": [expert_actions(env)[0]]}
    recorder = recorders(env, index, seed, truth) if recorders is not None else None
    return _Episode(index, obs, seen, recorder)


def _advance(env, episode: _Episode, action: np.ndarray, frame, truth: SlotTruth | None) -> bool:
    """Take the episode's next action (with ``truth``, a slot method's: its slot errors classified
    once); True when the episode has ended."""
    if frame is not None:  # a slot method's: the next frame is bound from this one
        episode.binding = frame.binding
    errors = None
    if truth is not None:
        errors = slot_errors(episode.obs["seg"], frame.binding.masks, truth.slot_objects, truth.relevant_ids)
        episode.seen["errors"].append(errors)
    episode.seen["actions"].append(action)
    step = episode.step
    if episode.recorder is not None:
        poses = {name: np.concatenate(env.get_object_pose(name)) for name in env.task.object_names}
        expert = episode.seen["expert"][step] if step < len(episode.seen["expert"]) else None
        episode.recorder.log_step(
            step, env.sim_steps / env.backend.sim_hz, episode.obs, frame, action, expert, poses, errors
        )
    episode.obs, _, terminated, truncated, info = env.step(action)
    episode.step += 1
    if terminated or truncated or episode.step == env.task.max_keyframes:
        episode.success = bool(info["success"])
        return True
    return False


def _finish(episode: _Episode, env, truth: SlotTruth | None) -> FinishedRollout:
    """An ended rollout, its failure attributed (a slot method's) and its recording finished."""
    seen = episode.seen
    attribution = None
    if truth is not None and not episode.success:
        attribution = attribute_failure(seen["errors"], env.objects, seen["actions"], seen["expert"])
    recording = None
    if episode.recorder is not None:
        recording = str(episode.recorder.finish(episode.success, attribution))
    first_keyframe_error = float(np.linalg.norm(seen["actions"][0][:3] - seen["expert"][0][:3]))
    return FinishedRollout(episode.success, first_keyframe_error, attribution, recording, seen["actions"])
