"""The where pipeline's loops over mask pixels and slots, compiled with numba.

Why compiled: screening, NMS, ROI pooling and binding are a few thousand additions per mask,
but as numpy calls they took over a hundred calls a frame, and on these machines the calls'
overhead cost more than the arithmetic (0.6-1.2 ms a frame at 20 masks against a 0.5 ms goal).
A loop can also stay inside each mask's bounding box. The kernels are compiled once per machine
(`pocr-bench setup` does it) and cached next to this file, or in numba's user cache when that
is read-only.

Masks come in as ``uint8`` views of boolean arrays (0 or 1 a byte), read 8 pixels at
a time as 64-bit words where a count allows.
"""

from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np


def mask_statistics(masks: np.ndarray, background: np.ndarray | None = None):
    """(M, H, W) boolean masks and an (H, W) background -> each mask's pixel count, its pixels
    on the background, and its bounding box (M, 4) as rows [top, bottom) and columns
    [left, right); an empty mask's box is empty (all zeros)."""
    return _statistics(*_as_words(masks, background))


def _as_words(masks: np.ndarray, background: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Masks and background as bytes whose rows can be read as 64-bit words: padded to a
    multiple of 8 pixels where they are not (zeros change no count and no box)."""
    height, width = masks.shape[1:]
    if background is None:
        background = np.zeros((height, width), dtype=bool)
    padding = -width % 8
    if padding:
        masks = np.pad(masks, ((0, 0), (0, 0), (0, padding)))
        background = np.pad(background, ((0, 0), (0, padding)))
    return as_bytes(masks), as_bytes(background)


BYTE_SUM = np.uint64(0x0101010101010101)  # a word times this holds the sum of its bytes in the top byte
TOP_BYTE = np.uint64(56)


@numba.njit(cache=True, nogil=True)
def _statistics(masks: np.ndarray, background: np.ndarray):
    count, height, width = masks.shape
    words = masks.view(np.uint64)
    background_words = background.view(np.uint64)
    per_row = words.shape[2]
    area = np.zeros(count, np.int64)
    on_background = np.zeros(count, np.int64)
    boxes = np.zeros((count, 4), np.int64)
    for m in range(count):
        top, bottom, left, right = height, 0, width, 0
        for y in range(height):
            row = words[m, y]
            occupied = np.uint64(0)
            for k in range(per_row):
                occupied |= row[k]
            if occupied == 0:  # most rows of a mask are empty: 8 pixels a test
                continue
            pixels = np.uint64(0)
            shared = np.uint64(0)
            for k in range(per_row):  # pixels are 0 or 1 bytes: at most 8 a word, no carry
                pixels += (row[k] * BYTE_SUM) >> TOP_BYTE
                shared += ((row[k] & background_words[y, k]) * BYTE_SUM) >> TOP_BYTE
            area[m] += pixels
            on_background[m] += shared
            top = min(top, y)
            bottom = y + 1
            first = 0
            while row[first] == 0:
                first += 1
            first *= 8
            while masks[m, y, first] == 0:
                first += 1
            last = per_row - 1
            while row[last] == 0:
                last -= 1
            last = last * 8 + 7
            while masks[m, y, last] == 0:
                last -= 1
            left = min(left, first)
            right = max(right, last + 1)
        if area[m]:
            boxes[m, 0], boxes[m, 1], boxes[m, 2], boxes[m, 3] = top, bottom, left, right
    return area, on_background, boxes


KEPT, SCREENED, SUPPRESSED, TOO_SMALL = 0, 1, 2, 3


def greedy_suppression(
    masks: np.ndarray,
    background: np.ndarray | None,
    max_mask_overlap: float,
    max_background_overlap: float,
    min_area: int,
):
    """Greedy NMS by foreground area in one call: -> each mask's fate (KEPT, SCREENED,
    SUPPRESSED or TOO_SMALL), the visiting order (largest foreground area first, ties by
    index) and the masks' bounding boxes (as :func:`mask_statistics`)."""
    return _suppression(*_as_words(masks, background), max_mask_overlap, max_background_overlap, min_area)


@numba.njit(cache=True, nogil=True)
def _suppression(masks, background, max_mask_overlap, max_background_overlap, min_area):
    area, on_background, boxes = _statistics(masks, background)
    count, height = masks.shape[:2]
    words = masks.view(np.uint64)
    order = np.argsort(on_background - area, kind="mergesort")  # stable, as the rule's ties
    fate = np.full(count, KEPT, np.int8)
    covered = np.zeros((height, words.shape[2]), np.uint64)  # the kept masks' union, 8 pixels a word
    any_kept = False
    for i in order:
        # Size and background share first: they do not depend on what was kept before.
        if area[i] < min_area:
            fate[i] = TOO_SMALL
            continue
        if on_background[i] > max_background_overlap * area[i]:
            fate[i] = SCREENED
            continue
        top, bottom = boxes[i, 0], boxes[i, 1]
        first_word, end_word = boxes[i, 2] // 8, (boxes[i, 3] + 7) // 8
        if any_kept:
            overlap = np.uint64(0)
            for y in range(top, bottom):
                for k in range(first_word, end_word):
                    overlap += ((words[i, y, k] & covered[y, k]) * BYTE_SUM) >> TOP_BYTE
            if overlap > max_mask_overlap * area[i]:
                fate[i] = SUPPRESSED
                continue
        any_kept = True
        for y in range(top, bottom):
            for k in range(first_word, end_word):
                covered[y, k] |= words[i, y, k]
    return fate, order, boxes


@numba.njit(cache=True, nogil=True)
def _cells_meeting(spans: np.ndarray, start: int, end: int) -> tuple[int, int]:
    """The first and last cells whose pixel spans meet pixels [start, end)."""
    first = 0
    while spans[first, 1] <= start:
        first += 1
    last = len(spans) - 1
    while spans[last, 0] >= end:
        last -= 1
    return first, last


@numba.njit(cache=True, nogil=True)
def pool_inside(
    masks: np.ndarray,
    which: np.ndarray,
    boxes: np.ndarray,
    feature_map: np.ndarray,
    row_shares: np.ndarray,
    row_spans: np.ndarray,
    column_shares: np.ndarray,
    column_spans: np.ndarray,
):
    """Each of ``masks[which]``'s descriptors: the (C, h, w) feature map averaged over the
    cells the mask covers, each cell weighted by the share of its area the mask's pixels fill;
    and the mask's normalised (x, y) centroid. ``row_shares[i, y]`` is how much of cell row i's
    height pixel row y covers, nonzero for y in ``row_spans[i]`` (likewise for columns; see
    :func:`cell_shares`). A mask with no pixels takes the centre cell and centroid (0.5, 0.5)."""
    height, width = masks.shape[1:]
    channels, cells_down, cells_across = feature_map.shape
    count = len(which)
    pooled = np.zeros((count, channels), np.float32)
    centroids = np.full((count, 2), 0.5, np.float32)
    coverage = np.zeros((cells_down, cells_across))
    row_cover = np.zeros(cells_across)
    for out in range(count):
        m = which[out]
        top, bottom, left, right = boxes[m, 0], boxes[m, 1], boxes[m, 2], boxes[m, 3]
        if bottom <= top:
            pooled[out] = feature_map[:, cells_down // 2, cells_across // 2]
            continue
        first_row, last_row = _cells_meeting(row_spans, top, bottom)
        first_column, last_column = _cells_meeting(column_spans, left, right)
        # Plain loops throughout: numba's slice assignment and reductions are several times slower.
        for i in range(first_row, last_row + 1):
            for j in range(first_column, last_column + 1):
                coverage[i, j] = 0.0
        area = 0
        x_sum = 0.0
        y_sum = 0.0
        for y in range(top, bottom):
            row = masks[m, y]
            pixels = 0
            moment = 0
            for x in range(left, right):
                pixels += row[x]
                moment += row[x] * x
            if pixels == 0:
                continue
            area += pixels
            x_sum += moment
            y_sum += pixels * y
            # Cell by cell, each over its few pixels: a dense mask costs a few products a cell,
            # not a scatter per pixel.
            for j in range(first_column, last_column + 1):
                share = 0.0
                for x in range(max(left, column_spans[j, 0]), min(right, column_spans[j, 1])):
                    share += row[x] * column_shares[j, x]
                row_cover[j] = share
            for i in range(first_row, last_row + 1):
                weight = row_shares[i, y]
                if weight > 0:
                    for j in range(first_column, last_column + 1):
                        coverage[i, j] += weight * row_cover[j]
        total = 0.0
        for i in range(first_row, last_row + 1):
            for j in range(first_column, last_column + 1):
                total += coverage[i, j]
        for c in range(channels):
            acc = 0.0
            for i in range(first_row, last_row + 1):
                for j in range(first_column, last_column + 1):
                    acc += coverage[i, j] * feature_map[c, i, j]
            pooled[out, c] = acc / total
        centroids[out, 0] = (x_sum / area + 0.5) / width
        centroids[out, 1] = (y_sum / area + 0.5) / height
    return pooled, centroids


@numba.njit(cache=True, nogil=True)
def binding_costs(
    reference: np.ndarray,
    has_reference: np.ndarray,
    slot_features: np.ndarray,
    slot_centroids: np.ndarray,
    tracked: np.ndarray,
    features: np.ndarray,
    centroids: np.ndarray,
    position_weight: float,
):
    """(k, M) cost of giving candidate j to slot i: the cosine distance between the candidate's
    descriptor and the slot's (its reference, or as last seen where ``tracked``), plus
    ``position_weight`` times their centroids' distance for tracked slots; inf for a slot with
    neither a reference nor a sighting."""
    slots, channels = reference.shape
    count = features.shape[0]
    cost = np.empty((slots, count), np.float32)
    norms = np.empty(count)
    for j in range(count):
        norms[j] = max(np.sqrt(np.sum(features[j].astype(np.float64) ** 2)), 1e-8)
    for i in range(slots):
        if not (has_reference[i] or tracked[i]):
            cost[i] = np.inf
            continue
        slot = reference[i].astype(np.float64)
        if tracked[i]:
            slot = slot_features[i] / max(np.sqrt(np.sum(slot_features[i].astype(np.float64) ** 2)), 1e-8)
        for j in range(count):
            dot = 0.0
            for c in range(channels):
                dot += slot[c] * features[j, c]
            value = 1.0 - dot / norms[j]
            if tracked[i]:
                dx = slot_centroids[i, 0] - centroids[j, 0]
                dy = slot_centroids[i, 1] - centroids[j, 1]
                value += position_weight * np.sqrt(dx * dx + dy * dy)
            cost[i, j] = value
    return cost


@numba.njit(cache=True, nogil=True)
def assemble_binding(
    masks, candidates, rows, cols, cost, max_cost, features, centroids, slot_features, slot_centroids, seen
):
    """The slots after matching (``masks`` as 0/1 bytes; the slot masks come back as bytes too):
    slot ``rows[n]`` takes candidate ``cols[n]`` (mask
    ``masks[candidates[cols[n]]]``) where its cost is within ``max_cost``. Each slot keeps its
    descriptor and centroid as last seen when nothing takes it. -> slot masks (k, H, W), valid,
    assignment (candidate index or -1), descriptors, centroids, seen."""
    slots = cost.shape[0]
    height, width = masks.shape[1:]
    assignment = np.full(slots, -1, np.int64)
    for n in range(len(rows)):
        if cost[rows[n], cols[n]] <= max_cost:
            assignment[rows[n]] = cols[n]
    pixels = height * width
    slot_masks = np.zeros((slots, pixels), np.uint8)
    flat_masks = masks.reshape(masks.shape[0], pixels)
    new_features = slot_features.copy()
    new_centroids = slot_centroids.copy()
    new_seen = seen.copy()
    for slot in range(slots):
        taken = assignment[slot]
        if taken >= 0:
            source, target = flat_masks[candidates[taken]], slot_masks[slot]
            for p in range(pixels):  # a plain loop: numba's slice assignment is ten times slower
                target[p] = source[p]
            new_features[slot] = features[taken]
            new_centroids[slot] = centroids[taken]
            new_seen[slot] = True
    return (
        slot_masks.reshape(slots, height, width),
        assignment >= 0,
        assignment,
        new_features,
        new_centroids,
        new_seen,
    )


@numba.njit(cache=True, nogil=True)
def nearest_is_background(scores: np.ndarray, foreground: np.ndarray) -> np.ndarray:
    """(K, L) scores of L locations against K clusters -> (L,) float32: 1 where the best-scoring
    cluster (the first of equals, as ``argmax``) is not a foreground one, else 0."""
    clusters, locations = scores.shape
    background = np.zeros(locations, np.float32)
    for location in range(locations):
        best = 0
        for cluster in range(1, clusters):
            if scores[cluster, location] > scores[best, location]:
                best = cluster
        if not foreground[best]:
            background[location] = 1.0
    return background


@lru_cache(maxsize=16)
def cell_shares(size_in: int, size_out: int) -> tuple[np.ndarray, np.ndarray]:
    """(size_out, size_in) how much of each cell's span each pixel covers (an area-averaging
    resize's matrix), and each cell's pixels as [first, end), where that matrix is nonzero."""
    edges = np.linspace(0, size_in, size_out + 1)
    pixels = np.arange(size_in)
    overlap = np.clip(np.minimum(edges[1:, None], pixels + 1) - np.maximum(edges[:-1, None], pixels), 0, None)
    shares = overlap / overlap.sum(1, keepdims=True)
    touched = shares > 0
    spans = np.stack([touched.argmax(1), size_in - touched[:, ::-1].argmax(1)], axis=1).astype(np.int64)
    shares.setflags(write=False)
    spans.setflags(write=False)
    return shares, spans


def as_bytes(masks: np.ndarray) -> np.ndarray:
    """Boolean masks as contiguous ``uint8`` 0/1 (a view when they already are contiguous bools)."""
    return np.ascontiguousarray(masks, dtype=bool).view(np.uint8)
