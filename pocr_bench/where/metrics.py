"""Segmentation and binding metrics: FG-ARI and the paper's slot-binding accuracy."""

from __future__ import annotations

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


def binding_accuracy(gt_segs: list[np.ndarray], slot_masks: list[np.ndarray], object_ids, min_pixels: int = 1) -> tuple[float, int, int]:
    """The paper's procedure over one episode's frames (the first is the reference).

    At the reference frame every ground-truth object is matched to a slot by Hungarian matching
    on IoU; at every frame an object is correctly bound when the slot overlapping it most is the
    one it was matched to. Objects showing fewer than ``min_pixels`` pixels in a frame (absent or
    all but hidden) are not counted there.
    Returns (accuracy, correct, counted).
    """
    object_ids = list(object_ids)
    reference = iou_matrix(gt_masks(gt_segs[0], object_ids), slot_masks[0])
    rows, cols = linear_sum_assignment(-reference)
    assigned = {object_ids[r]: c for r, c in zip(rows, cols) if reference[r, c] > 0}
    correct = counted = 0
    for seg, masks in zip(gt_segs, slot_masks):
        present = [o for o in object_ids if (seg == o).sum() >= min_pixels]
        if not present:
            continue
        overlap = iou_matrix(gt_masks(seg, present), masks)
        for row, obj in enumerate(present):
            counted += 1
            best = int(np.argmax(overlap[row])) if overlap[row].max() > 0 else -1
            correct += int(obj in assigned and best == assigned[obj])
    return (correct / counted if counted else 1.0), correct, counted
