"""Counterfactual replays: had this one part been right, would the failed rollout have succeeded?

A failed rollout is run again on its seed, with one part replaced by its oracle from a step on
and everything else as it was (the policy, the observer, the seeds):

- ``gt_masks``: the ground-truth masks as the segmenter's proposals (screening, NMS and binding
  still run);
- ``gt_binding``: the segmenter's masks, but each slot gets the proposal that best covers its
  reference object;
- ``expert_keyframe``: the policy's action at that one step replaced by the scripted expert's
  keyframe for that step, planned on the scene as it is then; the policy continues after it.
  Where the expert has no keyframe for the step (the policy took more steps than it plans), the
  swap cannot be made, and the replay says so.

Steps before the branching step are the original's: the simulator and the pipeline are
deterministic and an evaluation steps its episodes one at a time (``parallel_episodes`` 1), so
re-running from the seed's reset restores the episode exactly (tested: a replay without a swap
gives back the original's actions).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..demos.expert import resolve_waypoint
from ..where.gt import GroundTruthSegmenter

SWAPS = ("gt_masks", "gt_binding", "expert_keyframe")
WHERE_SWAPS = ("gt_masks", "gt_binding")


@dataclass(frozen=True)
class Oracle:
    """A part of the where pipeline replaced by the ground truth, for one frame."""

    swap: str  # one of WHERE_SWAPS
    slot_objects: np.ndarray  # each slot's reference object, as the env numbers them

    def where_inputs(self, representation, seg: np.ndarray, envs: list) -> dict:
        """What :meth:`SlotRepresentation.observe` takes to make the swap."""
        if self.swap == "gt_masks":
            robot = next(i for i, name in envs[0].objects.items() if name == "robot")
            truth = GroundTruthSegmenter(robot, representation.pipeline.config.include_robot)
            return {"proposals": [truth.propose(None, frame) for frame in seg]}
        return {"rebind": self._bind_by_truth}

    def _bind_by_truth(self, frame, seg: np.ndarray):
        """Each slot gets the kept proposal that covers its reference object best (by IoU); a slot
        whose object no kept proposal touches is left empty."""
        binding = frame.binding
        masks = np.zeros_like(binding.masks)
        valid = np.zeros_like(binding.valid)
        assignment = np.full_like(binding.assignment, -1)
        kept = list(frame.kept)
        for slot, obj in enumerate(self.slot_objects):
            truth = seg == obj
            if not obj or not truth.any() or not kept:
                continue
            overlaps = [
                (frame.proposals[k] & truth).sum() / max((frame.proposals[k] | truth).sum(), 1) for k in kept
            ]
            best = int(np.argmax(overlaps))
            if overlaps[best] > 0:
                masks[slot], valid[slot], assignment[slot] = frame.proposals[kept[best]], True, kept[best]
        rebound = dataclasses.replace(binding, masks=masks, valid=valid, assignment=assignment)
        return dataclasses.replace(frame, binding=rebound)


@dataclass
class Intervention:
    """One swap from ``start`` on: a where swap for every frame from then, the expert's keyframe
    at that one step. ``made`` tells whether the swap happened (the expert may have no keyframe)."""

    swap: str
    start: int
    slot_objects: np.ndarray | None = None  # for the where swaps
    made: bool = False

    def __post_init__(self):
        if self.swap not in SWAPS:
            raise ValueError(f"unknown swap {self.swap!r}: one of {', '.join(SWAPS)}")

    def oracle_at(self, step: int) -> Oracle | None:
        if self.swap in WHERE_SWAPS and step >= self.start:
            self.made = True
            return Oracle(self.swap, self.slot_objects)
        return None

    def action_at(self, step: int, env, action: np.ndarray) -> np.ndarray:
        if self.swap != "expert_keyframe" or step != self.start:
            return action

        if step >= len(env.task.expert):
            return action  # the expert plans no keyframe this late: the swap is not made
        self.made = True
        return np.asarray(resolve_waypoint(env, env.task.expert[step]), dtype=np.float32)


@dataclass(frozen=True)
class Replay:
    swap: str
    start: int
    made: bool  # False: the swap could not be made (see Intervention)
    success: bool
    actions: list


def replay(env, policy, observer, seed: int, swap: str, start: int, recorder=None) -> Replay:
    """The rollout of ``seed`` again, with ``swap`` from step ``start`` (recorded by ``recorder``,
    a :class:`~pocr_bench.viz.recorders.RolloutRecorder`, when given)."""
    # start-up: the viewer and the reports read SWAPS without torch
    from .evaluate import SlotTruth, evaluate  # noqa: PLC0415

    slot_objects = SlotTruth.of(env, observer).slot_objects if swap in WHERE_SWAPS else None
    intervention = Intervention(swap, start, slot_objects)
    result = evaluate([env], policy, observer, [seed], _only(recorder), intervention)
    return Replay(swap, start, intervention.made, result.successes[0], result.actions[0])


def rerun_original(env, policy, observer, seed: int, recorder=None) -> tuple[bool, list]:
    """The rollout of ``seed`` as the evaluation ran it: what every replay branches from."""
    from .evaluate import evaluate  # noqa: PLC0415 (start-up: as in replay)

    result = evaluate([env], policy, observer, [seed], _only(recorder))
    return result.successes[0], result.actions[0]


def _only(recorder):
    """``evaluate``'s recorders for one rollout recorded by ``recorder`` (None: not recorded)."""
    return None if recorder is None else lambda *_: recorder


def parting_step(original: list, replayed: list) -> int | None:
    """The first step whose keyframe action differs between two rollouts of one seed (one ending
    before the other counts), None when they act alike throughout."""
    for step in range(max(len(original), len(replayed))):
        if (
            step >= len(original)
            or step >= len(replayed)
            or not np.array_equal(original[step], replayed[step])
        ):
            return step
    return None
