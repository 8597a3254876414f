"""Greedy non-maximum suppression of masks by foreground area (POCR, Section III-A).

Candidates are visited largest foreground area first; a mask is kept when the share of it that
overlaps already kept masks, and the share of it that lies on the background, are both within
their thresholds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class NmsResult:
    kept: list[int] = field(default_factory=list)  # in the order kept
    screened: list[int] = field(default_factory=list)  # dropped for lying on the background
    suppressed: list[int] = field(default_factory=list)  # dropped for overlapping a kept mask
    too_small: list[int] = field(default_factory=list)


def suppress(
    masks: np.ndarray,
    background: np.ndarray | None = None,
    max_mask_overlap: float = 0.3,
    max_background_overlap: float = 0.5,
    min_area: int = 1,
) -> NmsResult:
    """Greedy NMS, saying why each dropped mask was dropped (the debugger shows it)."""
    result = NmsResult()
    count = len(masks)
    if count == 0:
        return result
    # Masks packed 64 pixels to a word: every overlap test is an AND and a popcount.
    packed = _pack(masks.reshape(count, -1))
    area = np.bitwise_count(packed).sum(1, dtype=np.int64)
    if background is None:
        on_background = np.zeros(count, dtype=np.int64)
    else:
        on_background = np.bitwise_count(packed & _pack(background.reshape(1, -1))).sum(1, dtype=np.int64)
    # Size and background share do not depend on the visiting order: decided for all at once.
    small = (area < min_area).tolist()
    screened = (on_background > max_background_overlap * area).tolist()
    limits = (max_mask_overlap * area).tolist()
    covered = np.zeros(packed.shape[1], dtype=packed.dtype)
    for i in np.argsort(-(area - on_background), kind="stable").tolist():
        if small[i]:
            result.too_small.append(i)
        elif screened[i]:
            result.screened.append(i)
        elif result.kept and int(np.bitwise_count(packed[i] & covered).sum()) > limits[i]:
            result.suppressed.append(i)
        else:
            result.kept.append(i)
            covered |= packed[i]
    return result


def _pack(flat: np.ndarray) -> np.ndarray:
    """(N, P) bool -> (N, ceil(P / 64)) uint64 bit planes (zero-padded)."""
    packed = np.packbits(flat.astype(bool, copy=False), axis=1)
    padding = -packed.shape[1] % 8
    if padding:
        packed = np.pad(packed, ((0, 0), (0, padding)))
    return packed.view(np.uint64)


def greedy_nms(
    masks: np.ndarray,
    background: np.ndarray | None = None,
    max_mask_overlap: float = 0.3,
    max_background_overlap: float = 0.5,
    min_area: int = 1,
) -> list[int]:
    """Indices of the kept masks, in the order kept (largest foreground area first)."""
    return suppress(masks, background, max_mask_overlap, max_background_overlap, min_area).kept
