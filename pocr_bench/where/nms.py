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
    flat = masks.reshape(count, -1).astype(bool)
    area = flat.sum(1)
    if background is None:
        on_background = np.zeros(count)
    else:
        on_background = (flat & background.reshape(1, -1)).sum(1)
    foreground_area = area - on_background
    covered = np.zeros(flat.shape[1], dtype=bool)
    kept = []
    for i in np.argsort(-foreground_area, kind="stable"):
        if area[i] < min_area:
            continue
        if on_background[i] > max_background_overlap * area[i]:
            continue
        if (flat[i] & covered).sum() > max_mask_overlap * area[i]:
            continue
        kept.append(int(i))
        covered |= flat[i]
    return kept
