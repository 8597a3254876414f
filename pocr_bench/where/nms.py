"""Greedy non-maximum suppression of masks by foreground area (POCR, Section III-A).

Candidates are visited largest foreground area first; a mask is kept when the share of it that
overlaps already kept masks, and the share of it that lies on the background, are both within
their thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import kernels


@dataclass
class NmsResult:
    kept: list[int] = field(default_factory=list)  # in the order kept
    screened: list[int] = field(default_factory=list)  # dropped for lying on the background
    suppressed: list[int] = field(default_factory=list)  # dropped for overlapping a kept mask
    too_small: list[int] = field(default_factory=list)
    # (M, 4) every proposal's bounding box, rows [top, bottom) and columns [left, right)
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.int64))


def suppress(
    masks: np.ndarray,
    background: np.ndarray | None = None,
    max_mask_overlap: float = 0.3,
    max_background_overlap: float = 0.5,
    min_area: int = 1,
) -> NmsResult:
    """Greedy NMS, saying why each dropped mask was dropped (the debugger shows it)."""
    result = NmsResult()
    if len(masks) == 0:
        return result
    fate, order, result.boxes = kernels.greedy_suppression(
        masks, background, max_mask_overlap, max_background_overlap, min_area
    )
    lists = {
        kernels.KEPT: result.kept,
        kernels.SCREENED: result.screened,
        kernels.SUPPRESSED: result.suppressed,
        kernels.TOO_SMALL: result.too_small,
    }
    for i, why in zip(order.tolist(), fate[order].tolist()):
        lists[why].append(i)
    return result


def greedy_nms(
    masks: np.ndarray,
    background: np.ndarray | None = None,
    max_mask_overlap: float = 0.3,
    max_background_overlap: float = 0.5,
    min_area: int = 1,
) -> list[int]:
    """Indices of the kept masks, in the order kept (largest foreground area first)."""
    return suppress(masks, background, max_mask_overlap, max_background_overlap, min_area).kept
