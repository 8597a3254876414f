"""Slot binding: match each frame's masks to the reference frame's slots (POCR, Section III-A).

Every candidate mask is described by ROI-pooling a dense feature map inside it; the cost of
giving candidate j to slot i is the cosine distance between their descriptors. Hungarian
matching (``scipy.optimize.linear_sum_assignment``) gives each slot at most one mask; slots
without a match, or matched above ``max_cost``, are empty.

An episode's first frame is matched to the reference slots on appearance alone (objects sit
anywhere in a new episode). Later frames are matched to each slot as it was last seen in this
episode, with a term on centroid distance as well: this keeps look-alike objects (two identical
tomatoes, a dark handset and its dark base) in their slots, which appearance cannot, and brings
an object back to its own slot after it was hidden for a while.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment


@lru_cache(maxsize=16)
def _area_matrix(size_in: int, size_out: int) -> np.ndarray:
    """(size_out, size_in) weights averaging input pixels over each output cell's span."""
    edges = np.linspace(0, size_in, size_out + 1)
    pixels = np.arange(size_in)
    overlap = np.clip(np.minimum(edges[1:, None], pixels + 1) - np.maximum(edges[:-1, None], pixels), 0, None)
    return (overlap / overlap.sum(1, keepdims=True)).astype(np.float32)


def describe(feature_map: np.ndarray, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ROI-pooled descriptors (M, C) and normalised centroids (M, 2) of masks."""
    channels, h, w = feature_map.shape
    count, height, width = masks.shape
    if count == 0:
        return np.zeros((0, channels), dtype=np.float32), np.zeros((0, 2), dtype=np.float32)
    # One product gives, per mask row, its area-downsampled columns, its pixel count and its x
    # moment; the rows are then downsampled by a second product. Only rows with pixels enter the
    # first (a mask covers a few of the frame's rows; an empty row's results are zeros anyway).
    which, rows = np.nonzero(masks.any(2))
    per_row = np.zeros((count, height, w + 2), dtype=np.float32)
    per_row[which, rows] = masks[which, rows].astype(np.float32) @ _row_reducer(width, w)
    coverage = _area_matrix(height, h) @ per_row[:, :, :w]
    weights = coverage.reshape(count, h * w)
    for i in np.nonzero(weights.sum(1) <= 1e-6)[0]:  # an empty mask: take the cell at its centre
        weights[i, (h // 2) * w + w // 2] = 1.0
    weights /= weights.sum(1, keepdims=True)
    row_counts = per_row[:, :, w + 1]
    area = row_counts.sum(1)
    moments = np.stack([per_row[:, :, w].sum(1), row_counts @ _pixel_axis(height)], axis=1)
    mask_centroids = np.where(area[:, None] > 0, moments / np.maximum(area, 1)[:, None], 0.5)
    return weights @ feature_map.reshape(channels, -1).T, mask_centroids.astype(np.float32)


def roi_pool(feature_map: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """(C, h, w) features averaged inside each (H, W) mask, weighted by pixel coverage: (M, C)."""
    return describe(feature_map, masks)[0]


@lru_cache(maxsize=16)
def _row_reducer(width: int, cells: int) -> np.ndarray:
    """(width, cells + 2): area weights onto ``cells`` columns, then x centres, then ones."""
    return np.concatenate(
        [_area_matrix(width, cells).T, _pixel_axis(width)[:, None], np.ones((width, 1), np.float32)], axis=1
    )


@lru_cache(maxsize=16)
def _pixel_axis(size: int) -> np.ndarray:
    """Normalised centres of ``size`` pixels along one axis."""
    return ((np.arange(size, dtype=np.float32) + 0.5) / size).astype(np.float32)


@lru_cache(maxsize=16)
def _pixel_centres(height: int, width: int) -> np.ndarray:
    """(H*W, 3): normalised x, y of every pixel centre, and 1 (for the area)."""
    ys, xs = np.mgrid[:height, :width].astype(np.float32)
    return np.stack(
        [(xs.ravel() + 0.5) / width, (ys.ravel() + 0.5) / height, np.ones(height * width, np.float32)], axis=1
    )


def _centroids(flat_masks: np.ndarray, height: int, width: int) -> np.ndarray:
    moments = flat_masks @ _pixel_centres(height, width)
    area = moments[:, 2:]
    return np.where(area > 0, moments[:, :2] / np.maximum(area, 1), 0.5).astype(np.float32)


def centroids(masks: np.ndarray) -> np.ndarray:
    """Normalised (x, y) centroids of masks; (0.5, 0.5) for an empty mask."""
    count, height, width = masks.shape
    if count == 0:
        return np.zeros((0, 2), dtype=np.float32)
    return _centroids(masks.reshape(count, -1).astype(np.float32), height, width)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-8)


@dataclass
class Binding:
    masks: np.ndarray  # (k, H, W) bool, empty where the slot is unmatched
    valid: np.ndarray  # (k,) bool
    assignment: np.ndarray  # (k,) index into the candidates, -1 when unmatched
    cost: np.ndarray  # (k, M) the cost matrix that was matched (inf for slots never bound)
    features: np.ndarray  # (k, C) each slot's descriptor as last seen in the episode
    centroids: np.ndarray  # (k, 2) each slot's centroid as last seen
    seen: np.ndarray  # (k,) bool: the slot has been bound at some frame of the episode


class SlotBinder:
    def __init__(
        self,
        reference_features: np.ndarray,
        num_slots: int = 10,
        position_weight: float = 1.0,
        max_cost: float = np.inf,
    ):
        if len(reference_features) > num_slots:
            raise ValueError(f"{len(reference_features)} reference slots exceed num_slots={num_slots}")
        reference = np.asarray(reference_features, dtype=np.float32)
        self.reference = np.zeros((num_slots, reference.shape[1]), dtype=np.float32)
        self.reference[: len(reference)] = _unit(reference)
        self.has_reference = np.arange(num_slots) < len(reference)
        self.num_slots = num_slots
        self.position_weight = position_weight
        self.max_cost = max_cost

    def cost_matrix(
        self, features: np.ndarray, candidate_centroids: np.ndarray, previous: Binding | None = None
    ) -> np.ndarray:
        candidates = _unit(np.asarray(features, dtype=np.float32))
        slots = self.reference.copy()
        tracked = np.zeros(self.num_slots, dtype=bool)
        if previous is not None:
            tracked = previous.seen
            slots[tracked] = _unit(previous.features[tracked])
        cost = 1.0 - slots @ candidates.T
        if previous is not None and self.position_weight:
            distance = np.linalg.norm(previous.centroids[:, None] - candidate_centroids[None], axis=-1)
            cost[tracked] += self.position_weight * distance[tracked]
        cost[~(self.has_reference | tracked)] = np.inf
        return cost

    def bind(
        self,
        masks: np.ndarray,
        features: np.ndarray,
        previous: Binding | None = None,
        candidate_centroids: np.ndarray | None = None,
    ) -> Binding:
        shape = masks.shape[1:]
        if candidate_centroids is None:
            candidate_centroids = centroids(masks)
        cost = (
            self.cost_matrix(features, candidate_centroids, previous)
            if len(masks)
            else np.zeros((self.num_slots, 0), np.float32)
        )
        assignment = np.full(self.num_slots, -1)
        usable = np.nonzero(np.isfinite(cost).any(1))[0]
        if cost.size and len(usable):
            rows, cols = linear_sum_assignment(cost[usable])
            for r, c in zip(usable[rows], cols):
                if cost[r, c] <= self.max_cost:
                    assignment[r] = c
        valid = assignment >= 0
        slot_masks = np.zeros((self.num_slots,) + shape, dtype=bool)
        slot_masks[valid] = masks[assignment[valid]]
        # Each slot remembers its object as last seen, so an unmatched slot keeps its memory.
        slot_features = previous.features.copy() if previous is not None else np.zeros_like(self.reference)
        slot_centroids = (
            previous.centroids.copy()
            if previous is not None
            else np.zeros((self.num_slots, 2), dtype=np.float32)
        )
        seen = previous.seen | valid if previous is not None else valid.copy()
        slot_features[valid] = np.asarray(features, dtype=np.float32)[assignment[valid]]
        slot_centroids[valid] = candidate_centroids[assignment[valid]]
        return Binding(slot_masks, valid, assignment, cost, slot_features, slot_centroids, seen)


def location_features(masks: np.ndarray, valid: np.ndarray, kind: str) -> np.ndarray:
    """Per-slot location: 'bbox' (x1, y1, x2, y2 normalised), 'centroid' (x, y) or 'none'."""
    count = len(masks)
    if kind == "none":
        return np.zeros((count, 0), dtype=np.float32)
    if kind == "centroid":
        out = centroids(masks)
        out[~valid] = 0.0
        return out
    if kind != "bbox":
        raise ValueError(f"unknown location {kind!r}: use bbox, centroid or none")
    out = np.zeros((count, 4), dtype=np.float32)
    h, w = masks.shape[1:]
    for i in np.nonzero(valid)[0]:
        ys, xs = np.nonzero(masks[i])
        if len(ys):
            out[i] = (xs.min() / w, ys.min() / h, (xs.max() + 1) / w, (ys.max() + 1) / h)
    return out
