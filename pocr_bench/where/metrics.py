"""Segmentation and binding metrics: FG-ARI, and the one classifier of slot errors.

:func:`slot_errors` is the only place that decides whether an object was missed or held by the
wrong slot. Segcheck (the paper's binding accuracy and its recordings), the rollout recordings
and failure attribution all call it, each with its own expected-slot map and thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment


def adjusted_rand_index(true_labels: np.ndarray, predicted_labels: np.ndarray) -> float:
    """ARI from the contingency table; 1.0 when both sides are a single cluster."""
    true_labels = np.asarray(true_labels).ravel()
    predicted_labels = np.asarray(predicted_labels).ravel()
    n = true_labels.size
    if n == 0:
        return 1.0
    _, t = np.unique(true_labels, return_inverse=True)
    _, p = np.unique(predicted_labels, return_inverse=True)
    table = np.zeros((t.max() + 1, p.max() + 1), dtype=np.int64)
    np.add.at(table, (t, p), 1)
    pairs = lambda x: (x * (x - 1) / 2.0).sum()  # noqa: E731
    index = pairs(table)
    rows, cols = pairs(table.sum(1)), pairs(table.sum(0))
    total = n * (n - 1) / 2.0
    expected = rows * cols / total if total else 0.0
    maximum = (rows + cols) / 2.0
    if maximum == expected:  # both partitions trivial (one cluster each, or all singletons)
        return 1.0
    return float((index - expected) / (maximum - expected))


def fg_ari(gt_seg: np.ndarray, predicted_labels: np.ndarray) -> float:
    """Adjusted Rand index over pixels whose ground-truth label is not background."""
    foreground = gt_seg != 0
    return adjusted_rand_index(gt_seg[foreground], predicted_labels[foreground])


def labels_from_masks(masks: np.ndarray) -> np.ndarray:
    """A label map: slot i's pixels are i + 1, uncovered pixels 0 (a later slot wins ties)."""
    labels = np.zeros(masks.shape[1:], dtype=np.int32)
    for i, mask in enumerate(masks):
        labels[mask] = i + 1
    return labels


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a.reshape(len(a), -1).astype(np.float32)
    b = b.reshape(len(b), -1).astype(np.float32)
    intersection = a @ b.T
    union = a.sum(1)[:, None] + b.sum(1)[None] - intersection
    return np.where(union > 0, intersection / np.maximum(union, 1), 0.0)


def gt_masks(seg: np.ndarray, ids) -> np.ndarray:
    return seg[None] == np.asarray(list(ids))[:, None, None]


def best_slots(
    seg: np.ndarray, slot_masks: np.ndarray, object_ids, min_pixels: int = 1
) -> dict[int, tuple[int, float]]:
    """For each object showing at least ``min_pixels`` pixels: (the slot overlapping it most by
    IoU, that IoU); the slot is -1 when no slot overlaps it. Hidden objects are left out."""
    present = visible_objects(seg, object_ids, min_pixels)
    if not present:
        return {}
    overlap = iou_matrix(gt_masks(seg, present), slot_masks)
    best = {}
    for row, obj in enumerate(present):
        slot = int(np.argmax(overlap[row])) if overlap.shape[1] and overlap[row].max() > 0 else -1
        best[obj] = (slot, float(overlap[row, slot]) if slot >= 0 else 0.0)
    return best


def reference_assignment(seg: np.ndarray, slot_masks: np.ndarray, object_ids) -> dict[int, int]:
    """Object id -> slot, by Hungarian matching on IoU at an episode's reference frame."""
    object_ids = list(object_ids)
    reference = iou_matrix(gt_masks(seg, object_ids), slot_masks)
    rows, cols = linear_sum_assignment(-reference)
    return {object_ids[r]: int(c) for r, c in zip(rows, cols) if reference[r, c] > 0}


SEGMENTATION_MISS = "segmentation_miss"
BINDING_ERROR = "binding_error"


@dataclass(frozen=True)
class SlotError:
    kind: str  # SEGMENTATION_MISS or BINDING_ERROR
    object_id: int
    slot: int  # the slot holding the object (-1 for a miss)
    expected_slot: int  # the slot whose reference object it is (-1 when it has none)


def slot_errors(
    seg: np.ndarray,
    slot_masks: np.ndarray,
    slot_objects,
    object_ids,
    min_iou: float = 0.5,
    min_pixels: int = 8,
) -> list[SlotError]:
    """The visible objects among ``object_ids`` (at least ``min_pixels`` pixels in ``seg``) that
    are missed or wrongly bound in one frame; every other visible object is fine.

    ``slot_objects[i]`` is the object id slot ``i`` is expected to hold (0: none). An object is
    missed when no slot overlaps it by ``min_iou`` (with 0, when no slot overlaps it at all), and
    wrongly bound when the slot overlapping it most is expected to hold another object. Misses
    come first: a miss is the more basic failure.
    """
    slot_objects = np.asarray(slot_objects)
    errors = []
    for obj, (slot, iou) in best_slots(seg, slot_masks, object_ids, min_pixels).items():
        own = np.nonzero(slot_objects == obj)[0]
        expected = int(own[0]) if len(own) else -1
        if slot < 0 or iou < min_iou:
            errors.append(SlotError(SEGMENTATION_MISS, obj, -1, expected))
        elif slot_objects[slot] != obj:
            errors.append(SlotError(BINDING_ERROR, obj, slot, expected))
    return sorted(errors, key=lambda e: e.kind != SEGMENTATION_MISS)


def visible_objects(seg: np.ndarray, object_ids, min_pixels: int = 8) -> list[int]:
    return [o for o in object_ids if (seg == o).sum() >= min_pixels]


def slot_objects_of(assigned: dict[int, int], num_slots: int) -> np.ndarray:
    """An object -> slot assignment (:func:`reference_assignment`) as each slot's object id."""
    slots = np.zeros(num_slots, dtype=np.int64)
    for obj, slot in assigned.items():
        slots[slot] = obj
    return slots
