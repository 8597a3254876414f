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

from . import kernels


def describe(
    feature_map: np.ndarray, masks: np.ndarray, boxes: np.ndarray | None = None, which=None
) -> tuple[np.ndarray, np.ndarray]:
    """ROI-pooled descriptors (N, C) and normalised centroids (N, 2) of the (M, H, W) masks
    ``which`` (indices, default all): the (C, h, w) features averaged inside each mask, each
    cell weighted by how much of it the mask covers. ``boxes``: the (M, 4) masks' bounding
    boxes when known (:func:`kernels.mask_statistics`). Indices rather than ``masks[which]``:
    copying a frame's masks cost more than describing them."""
    channels, h, w = feature_map.shape
    count, height, width = masks.shape
    if boxes is None:
        boxes = kernels.mask_statistics(masks)[2]
    return kernels.pool_inside(
        kernels.as_bytes(masks),
        np.arange(count) if which is None else np.asarray(which, dtype=np.int64),
        boxes,
        feature_map.astype(np.float32, copy=False),  # any memory layout (the encoders give channels-last)
        *kernels.cell_shares(height, h),
        *kernels.cell_shares(width, w),
    )


def roi_pool(feature_map: np.ndarray, masks: np.ndarray) -> np.ndarray:
    """(C, h, w) features averaged inside each (H, W) mask, weighted by pixel coverage: (M, C)."""
    return describe(feature_map, masks)[0]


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
        self._no_features = np.zeros_like(self.reference)
        self._no_centroids = np.zeros((num_slots, 2), dtype=np.float32)
        self._unseen = np.zeros(num_slots, dtype=bool)

    def _last_seen(self, previous: Binding | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each slot's descriptor, centroid and whether it was seen, as of the previous frame."""
        if previous is None:  # an episode's first frame: appearance alone, against the references
            return self._no_features, self._no_centroids, self._unseen
        return previous.features, previous.centroids, previous.seen

    def cost_matrix(
        self, features: np.ndarray, candidate_centroids: np.ndarray, previous: Binding | None = None
    ) -> np.ndarray:
        return kernels.binding_costs(
            self.reference,
            self.has_reference,
            *self._last_seen(previous),
            np.ascontiguousarray(features, dtype=np.float32),
            np.ascontiguousarray(candidate_centroids, dtype=np.float32),
            float(self.position_weight),
        )

    def bind(
        self,
        masks: np.ndarray,
        features: np.ndarray,
        previous: Binding | None = None,
        candidate_centroids: np.ndarray | None = None,
        candidates=None,
    ) -> Binding:
        """Match the candidates, ``masks[candidates]`` (default all) described by ``features``
        and ``candidate_centroids``, to the slots; ``assignment`` indexes the candidates."""
        candidates = np.arange(len(masks)) if candidates is None else np.asarray(candidates, dtype=np.int64)
        if candidate_centroids is None:
            candidate_centroids = centroids(masks[candidates])
        features = np.ascontiguousarray(features, dtype=np.float32)
        candidate_centroids = np.ascontiguousarray(candidate_centroids, dtype=np.float32)
        cost = self.cost_matrix(features, candidate_centroids, previous)
        rows = cols = np.zeros(0, np.int64)
        usable = np.flatnonzero(np.isfinite(cost).any(1))
        if len(usable):
            rows, cols = linear_sum_assignment(cost[usable])
            rows = usable[rows]
        slot_bytes, valid, assignment, slot_features, slot_centroids, seen = kernels.assemble_binding(
            kernels.as_bytes(masks),
            candidates,
            rows,
            cols,
            cost,
            self.max_cost,
            features,
            candidate_centroids,
            *self._last_seen(previous),
        )
        return Binding(slot_bytes.view(bool), valid, assignment, cost, slot_features, slot_centroids, seen)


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
