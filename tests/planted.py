"""Planted slot bindings for the attribution and recording tests."""

import numpy as np


def slot_masks_for(seg: np.ndarray, order, num_slots: int) -> np.ndarray:
    """(num_slots, H, W) masks: slot ``i`` holds object ``order[i]`` exactly (0 or past the end: empty)."""
    masks = np.zeros((num_slots,) + seg.shape, bool)
    for slot, obj in enumerate(order):
        if obj:
            masks[slot] = seg == obj
    return masks
