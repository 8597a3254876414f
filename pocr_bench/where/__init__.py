"""Where: mask proposals, foreground screening, NMS and slot binding."""

from __future__ import annotations

from ..registry import SEGMENTERS


def reads_ground_truth(segmenter: str) -> bool:
    """Whether a segmenter's masks are the simulator's own (registered ``oracle=True``): nothing
    to cache, nothing to score against the ground truth."""
    return bool(SEGMENTERS.get(segmenter).info.get("oracle", False))


def screens(segmenter: str) -> bool:
    """Whether a segmenter's methods screen its masks for background by default (its proposals
    include background: registered ``proposes_background``)."""
    return bool(SEGMENTERS.get(segmenter).proposes_background)
