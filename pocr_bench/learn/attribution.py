"""Failure attribution: why did a rollout fail — the segmenter, the binding, or the policy?

A slot policy learns that slot ``i`` holds the object that slot ``i`` held in the task's
reference frame. A failed rollout is classified from its ground-truth masks, step by step:

- ``segmentation_miss``: a task-relevant object is visible but no slot holds it (no slot mask
  reaches ``min_iou`` with the object's ground-truth mask);
- ``binding_error``: a task-relevant object is held by a slot whose reference object is another
  one (the policy reads it as the wrong object);
- ``policy_error``: at every step every visible task-relevant object sat in its own slot, so the
  representation was right and the action was wrong.

The first step where a representation error shows decides the class (a miss outranks a binding
error at the same step). For a policy error the step is the first whose action is further than
``position_tolerance`` from the expert's or opens/closes the gripper the other way; it is None
when no expert action was given, or none differs. Task-relevant objects are those named in the
task's success conditions, expert waypoints and pouring table. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..task.spec import load_task
from ..where.metrics import BINDING_ERROR, SEGMENTATION_MISS, SlotError

POLICY_ERROR = "policy_error"
KINDS = (SEGMENTATION_MISS, BINDING_ERROR, POLICY_ERROR)


@dataclass(frozen=True)
class Attribution:
    kind: str  # one of KINDS
    step: int | None  # the first step where it went wrong (None: unknown)
    object: str | None  # the object that went wrong (None for a policy error)
    detail: str  # one readable sentence


def task_relevant_objects(task) -> list[str]:
    """Objects a task's success or expert depends on, in the task file's order."""
    spec = load_task(task)
    named = set()
    for condition in spec.success:
        for key in ("object", "region"):
            if key in condition.args:
                named.add(condition.args[key].partition("/")[0])
    for waypoint in spec.expert:
        named.update(frame.partition("/")[0] for frame in (waypoint.frame, waypoint.rotation_frame))
    if spec.pouring is not None:
        named.update((spec.pouring.source, spec.pouring.target.partition("/")[0]))
    return [name for name in spec.object_names if name in named]


def reference_slot_objects(
    reference_masks: np.ndarray, reference_seg: np.ndarray, num_slots: int
) -> np.ndarray:
    """(num_slots,) the ground-truth object id each reference slot covers most (0: none)."""
    owners = np.zeros(num_slots, dtype=np.int64)
    for slot, mask in enumerate(reference_masks[:num_slots]):
        ids, counts = np.unique(reference_seg[mask], return_counts=True)
        foreground = ids != 0
        if foreground.any():
            owners[slot] = ids[foreground][np.argmax(counts[foreground])]
    return owners


def same_objects_in(ids: np.ndarray, source: dict[int, str], target: dict[int, str]) -> np.ndarray:
    """Object ids of the ``source`` id map (id -> name) as the ``target`` map numbers the same
    objects, by name; 0 stays 0, and so becomes an object the target does not have. A task's
    variant numbers its objects otherwise: pick_up_cup's robot is 3, with the carrot and the
    banana added it is 5 and 3 is the carrot."""
    by_name = {name: i for i, name in target.items()}
    return np.array([by_name.get(source.get(int(i)), 0) if i else 0 for i in ids], dtype=np.int64)


def action_differs(predicted: np.ndarray, expert: np.ndarray, position_tolerance: float = 0.03) -> bool:
    """Whether a keyframe action (xyz, quaternion, gripper open) strays from the expert's."""
    predicted, expert = np.asarray(predicted, dtype=np.float64), np.asarray(expert, dtype=np.float64)
    far = np.linalg.norm(predicted[:3] - expert[:3]) > position_tolerance
    return bool(far or (predicted[7] >= 0.5) != (expert[7] >= 0.5))


def describe_error(error: SlotError, names: dict[int, str]) -> str:
    name = names.get(error.object_id, f"object {error.object_id}")
    own = f"slot {error.expected_slot}" if error.expected_slot >= 0 else "no slot"
    if error.kind == SEGMENTATION_MISS:
        return f"{name} is in no slot (its reference slot: {own})"
    return f"{name} is in slot {error.slot}, but its reference slot is {own}"


def attribute_failure(
    step_errors,
    names: dict[int, str],
    predicted_actions=None,
    expert_actions=None,
    position_tolerance: float = 0.03,
) -> Attribution:
    """Classify one failed rollout.

    ``step_errors[t]`` is :func:`~pocr_bench.where.metrics.slot_errors` of the task-relevant
    objects at the policy's step ``t`` (computed once per step, by the rollout loop); ``names``
    maps ids to object names. ``expert_actions[t]`` may be None where no expert action exists.
    """
    for step, errors in enumerate(step_errors):
        if errors:
            first = errors[0]
            return Attribution(
                first.kind,
                step,
                names.get(first.object_id, str(first.object_id)),
                describe_error(first, names),
            )
    predicted_actions = [] if predicted_actions is None else predicted_actions
    expert_actions = [] if expert_actions is None else expert_actions
    for step, (predicted, expert) in enumerate(zip(predicted_actions, expert_actions)):
        if expert is not None and action_differs(predicted, expert, position_tolerance):
            gap = np.linalg.norm(np.asarray(predicted[:3]) - np.asarray(expert[:3]))
            return Attribution(
                POLICY_ERROR,
                step,
                None,
                f"every task object was in its slot; the action is {100 * gap:.1f} cm from the expert's "
                f"(gripper open {predicted[7]:.2f} vs {expert[7]:.2f})",
            )
    return Attribution(
        POLICY_ERROR,
        None,
        None,
        "every task object was in its slot at every step; the actions led to failure",
    )
