"""Greedy non-maximum suppression of masks by foreground area (POCR, Section III-A).

Candidates are visited largest foreground area first; a mask is kept when the share of it that
overlaps already kept masks, and the share of it that lies on the background, are both within
their thresholds.
"""

from __future__ import annotations

import numpy as np


def greedy_nms(masks: np.ndarray, background: np.ndarray | None = None, max_mask_overlap: float = 0.3, max_background_overlap: float = 0.5, min_area: int = 1) -> list[int]:
    """Indices of the kept masks, in the order kept (largest foreground area first)."""
    count = len(masks)
    if count == 0:
        return []
    # Masks packed 8 pixels to a byte: every overlap test is an AND and a popcount.
    packed = np.packbits(masks.reshape(count, -1).astype(bool, copy=False), axis=1)
    area = np.bitwise_count(packed).sum(1, dtype=np.int64)
    if background is None:
        on_background = np.zeros(count, dtype=np.int64)
    else:
        on_background = np.bitwise_count(packed & np.packbits(background.reshape(-1))).sum(1, dtype=np.int64)
    covered = np.zeros(packed.shape[1], dtype=np.uint8)
    kept = []
    for i in np.argsort(-(area - on_background), kind="stable"):
        if area[i] < min_area or on_background[i] > max_background_overlap * area[i]:
            continue
        if kept and np.bitwise_count(packed[i] & covered).sum() > max_mask_overlap * area[i]:
            continue
        kept.append(int(i))
        covered |= packed[i]
    return kept
