"""Segmentation and binding scores: FG-ARI, and the slot errors segcheck counts."""

import numpy as np
from sklearn.metrics import adjusted_rand_score

from pocr_bench.where.metrics import (
    BINDING_ERROR,
    adjusted_rand_index,
    fg_ari,
    labels_from_masks,
    reference_assignment,
    slot_errors,
    slot_objects_of,
)


def test_ari_matches_sklearn_on_random_label_maps():
    rng = np.random.default_rng(0)
    for _ in range(100):
        gt = rng.integers(0, rng.integers(1, 6), size=(12, 12))
        pred = rng.integers(0, rng.integers(1, 6), size=(12, 12))
        foreground = gt != 0
        expected = adjusted_rand_score(gt[foreground], pred[foreground]) if foreground.any() else 1.0
        assert abs(fg_ari(gt, pred) - expected) < 1e-9
    assert adjusted_rand_index([3, 3, 3], [1, 1, 1]) == 1.0


def test_fg_ari_ignores_background_but_not_predicted_background():
    gt = np.zeros((4, 4), int)
    gt[:2] = 1
    gt[2:] = 2
    pred = gt.copy()
    pred[gt == 0] = 7
    assert fg_ari(gt, pred) == 1.0
    merged = np.ones_like(gt)
    assert fg_ari(gt, merged) < 0.01


def test_binding_accuracy_counts_swaps():
    seg = np.zeros((8, 8), int)
    seg[:4, :4] = 1
    seg[4:, 4:] = 2
    good = np.stack([seg == 1, seg == 2])
    swapped = good[::-1]
    # segcheck's procedure: the first frame assigns objects to slots, later frames are checked.
    assigned = reference_assignment(seg, good, [1, 2])
    assert assigned == {1: 0, 2: 1}
    expected = slot_objects_of(assigned, 2)
    assert slot_errors(seg, good, expected, [1, 2], min_iou=0.0, min_pixels=1) == []
    assert [e.kind for e in slot_errors(seg, swapped, expected, [1, 2], min_iou=0.0, min_pixels=1)] == [
        BINDING_ERROR,
        BINDING_ERROR,
    ]
    assert labels_from_masks(good)[0, 0] == 1 and labels_from_masks(good)[7, 7] == 2
