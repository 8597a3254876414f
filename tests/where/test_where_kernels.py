"""The where pipeline's compiled loops against plain numpy written from their definitions."""

import numpy as np
import pytest

from pocr_bench.where.binding import describe
from pocr_bench.where.kernels import mask_statistics
from pocr_bench.where.nms import suppress


def _random_masks(rng, count, shape):
    """Blobs of random size and place, some at the frame's edges, plus an empty and a full mask."""
    height, width = shape
    yy, xx = np.mgrid[:height, :width]
    masks = []
    for _ in range(count):
        cy, cx = rng.integers(0, height), rng.integers(0, width)
        ry, rx = rng.integers(1, max(2, height // 3)), rng.integers(1, max(2, width // 3))
        masks.append(((yy - cy) / ry) ** 2 + ((xx - cx) / rx) ** 2 <= 1)
    masks.append(np.zeros(shape, bool))
    masks.append(np.ones(shape, bool))
    return np.stack(masks)


SHAPES = [(128, 128), (37, 53), (20, 13), (9, 130)]  # widths off a multiple of 8 are padded


@pytest.mark.parametrize("shape", SHAPES)
def test_mask_statistics_count_pixels_background_and_boxes(shape):
    rng = np.random.default_rng(sum(shape))
    masks = _random_masks(rng, 12, shape)
    background = rng.random(shape) < 0.4
    area, on_background, boxes = mask_statistics(masks, background)
    assert area.tolist() == masks.sum((1, 2)).tolist()
    assert on_background.tolist() == (masks & background).sum((1, 2)).tolist()
    for mask, box in zip(masks, boxes):
        ys, xs = np.nonzero(mask)
        expected = [ys.min(), ys.max() + 1, xs.min(), xs.max() + 1] if len(ys) else [0, 0, 0, 0]
        assert box.tolist() == expected
    assert mask_statistics(masks)[1].tolist() == [0] * len(masks)  # no background given


def _cell_shares(size_in, size_out):
    """(size_out, size_in): how much of each cell's span each pixel covers, pixel by pixel."""
    edges = np.linspace(0, size_in, size_out + 1)
    shares = np.zeros((size_out, size_in))
    for cell in range(size_out):
        for pixel in range(size_in):
            shares[cell, pixel] = max(0.0, min(edges[cell + 1], pixel + 1) - max(edges[cell], pixel))
    return shares / shares.sum(1, keepdims=True)


@pytest.mark.parametrize(
    ("shape", "cells"), [((128, 128), (28, 28)), ((37, 53), (7, 9)), ((10, 13), (16, 16))]
)
def test_roi_pooling_is_the_coverage_weighted_mean_of_the_features(shape, cells):
    rng = np.random.default_rng(shape[1])
    masks = _random_masks(rng, 10, shape)
    features = rng.normal(size=(6,) + cells).astype(np.float32)
    pooled, centroids = describe(features, masks)
    rows, columns = _cell_shares(shape[0], cells[0]), _cell_shares(shape[1], cells[1])
    ys, xs = (np.mgrid[: shape[0], : shape[1]] + 0.5) / np.array(shape)[:, None, None]
    for mask, descriptor, centroid in zip(masks, pooled, centroids):
        if not mask.any():  # the centre cell, and the frame's centre
            np.testing.assert_array_equal(descriptor, features[:, cells[0] // 2, cells[1] // 2])
            assert centroid.tolist() == [0.5, 0.5]
            continue
        coverage = rows @ mask @ columns.T
        expected = (features * coverage).sum((1, 2)) / coverage.sum()
        np.testing.assert_allclose(descriptor, expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(centroid, [xs[mask].mean(), ys[mask].mean()], rtol=1e-6)
    # The encoders hand over channels-last feature maps: the same descriptors, bit for bit.
    channels_last = np.ascontiguousarray(features.transpose(1, 2, 0)).transpose(2, 0, 1)
    np.testing.assert_array_equal(describe(channels_last, masks)[0], pooled)


def _greedy_reference(masks, background, max_mask_overlap, max_background_overlap, min_area):
    area = masks.sum((1, 2))
    on_background = (masks & background).sum((1, 2))
    covered = np.zeros(masks.shape[1:], bool)
    kept, screened, suppressed, small = [], [], [], []
    for i in np.argsort(-(area - on_background), kind="stable"):
        if area[i] < min_area:
            small.append(i)
        elif on_background[i] > max_background_overlap * area[i]:
            screened.append(i)
        elif kept and (masks[i] & covered).sum() > max_mask_overlap * area[i]:
            suppressed.append(i)
        else:
            kept.append(i)
            covered |= masks[i]
    return kept, screened, suppressed, small


@pytest.mark.parametrize("seed", range(6))
def test_nms_equals_the_greedy_rule_on_overlapping_masks(seed):
    rng = np.random.default_rng(seed)
    shape = SHAPES[seed % len(SHAPES)]
    masks = _random_masks(rng, 25, shape)
    background = rng.random(shape) < 0.3
    for thresholds in ((0.3, 0.5, 8), (0.1, 0.2, 1), (1.0, 1.0, 0)):
        result = suppress(masks, background, *thresholds)
        found = (result.kept, result.screened, result.suppressed, result.too_small)
        assert found == _greedy_reference(masks, background, *thresholds)


def test_binding_costs_are_cosine_distance_plus_the_tracked_slots_position_term():
    from pocr_bench.where.binding import SlotBinder

    rng = np.random.default_rng(3)
    reference = rng.normal(size=(4, 8)).astype(np.float32)
    binder = SlotBinder(reference, num_slots=6, position_weight=0.3)  # slots 4 and 5 have no reference
    masks = _random_masks(rng, 5, (32, 40))
    features = rng.normal(size=(len(masks), 8)).astype(np.float32)
    previous = binder.bind(masks[:3], features[:3])
    assert previous.seen.sum() == 3  # one referenced slot stays unseen: its cost is by reference
    unit = lambda x: x / np.linalg.norm(x, axis=1, keepdims=True)  # noqa: E731
    first = 1 - unit(reference) @ unit(features).T
    np.testing.assert_allclose(binder.cost_matrix(features, np.zeros((len(masks), 2)))[:4], first, atol=1e-6)
    assert np.isinf(binder.cost_matrix(features, np.zeros((len(masks), 2)))[4:]).all()

    moved = rng.normal(size=features.shape).astype(np.float32)
    centroids = rng.random((len(masks), 2)).astype(np.float32)
    cost = binder.cost_matrix(moved, centroids, previous)
    for slot in range(6):
        if previous.seen[slot]:
            distance = np.linalg.norm(previous.centroids[slot] - centroids, axis=1)
            expected = 1 - unit(previous.features[slot : slot + 1]) @ unit(moved).T + 0.3 * distance
            np.testing.assert_allclose(cost[slot], expected[0], atol=1e-6)
        elif slot < 4:
            np.testing.assert_allclose(
                cost[slot], (1 - unit(reference[slot : slot + 1]) @ unit(moved).T)[0], atol=1e-6
            )
        else:
            assert np.isinf(cost[slot]).all()


def test_binding_a_subset_of_the_masks_by_index_is_binding_the_subset():
    from pocr_bench.where.binding import SlotBinder

    rng = np.random.default_rng(4)
    masks = _random_masks(rng, 8, (24, 24))
    features = rng.normal(size=(len(masks), 6)).astype(np.float32)
    binder = SlotBinder(features[:5], num_slots=5)
    candidates = [6, 1, 3, 0]
    by_index = binder.bind(masks, features[candidates], None, None, candidates)
    by_copy = binder.bind(masks[candidates], features[candidates])
    for field in ("masks", "valid", "assignment", "cost", "features", "centroids", "seen"):
        np.testing.assert_array_equal(getattr(by_index, field), getattr(by_copy, field))
    assert by_index.masks.dtype == bool and by_index.valid.sum() == len(candidates)
    for slot in np.nonzero(by_index.valid)[0]:
        np.testing.assert_array_equal(by_index.masks[slot], masks[candidates[by_index.assignment[slot]]])
    assert not by_index.masks[~by_index.valid].any()


def test_setup_compiles_every_kernel_a_frame_needs():
    """`pocr-bench setup` compiles the kernels so that a run's first frame does not: after
    ``compile_kernels`` a whole pipeline frame (128², channels-last features, screening)
    compiles nothing more."""
    import subprocess
    import sys

    script = """
import numba, numpy as np
from pocr_bench.where import kernels
from pocr_bench.where.binding import SlotBinder, describe
from pocr_bench.where.nms import suppress
from pocr_bench.where.screening import BackgroundModel
from pocr_bench.where.pipeline import compile_kernels
compile_kernels()
def compiled():
    kinds = numba.core.registry.CPUDispatcher
    return {n: len(f.signatures) for n, f in vars(kernels).items() if isinstance(f, kinds)}
before = compiled()
rng = np.random.default_rng(0)
masks = rng.random((6, 128, 128)) < 0.05
features = np.ascontiguousarray(rng.normal(size=(28, 28, 40)).astype(np.float32)).transpose(2, 0, 1)
model = BackgroundModel(rng.normal(size=(3, 40)).astype(np.float32), np.array([True, False, True]))
nms = suppress(masks, model.background_masks(features[None], (128, 128))[0], 0.9, 0.9, 1)
pooled, centroids = describe(features, masks, nms.boxes, nms.kept)
binder = SlotBinder(pooled, num_slots=8)
binder.bind(masks, pooled, binder.bind(masks, pooled, None, centroids, nms.kept), centroids, nms.kept)
assert len(nms.kept) > 1 and sum(before.values()) >= 6, (nms.kept, before)
assert compiled() == before, (before, compiled())
"""
    subprocess.run([sys.executable, "-c", script], check=True, timeout=300)


@pytest.mark.parametrize(
    ("cells", "frame"), [((28, 28), (128, 128)), ((16, 16), (128, 128)), ((7, 9), (53, 37))]
)
def test_background_masks_are_the_background_cells_resized_to_the_frame(cells, frame):
    import cv2

    from pocr_bench.where.screening import BackgroundModel

    rng = np.random.default_rng(cells[1])
    centroids = rng.normal(size=(5, 6)).astype(np.float32)
    model = BackgroundModel(centroids, np.array([True, False, True, False, False]))
    features = rng.normal(size=(3, 6) + cells).astype(np.float32)
    masks = model.background_masks(features, frame)
    assert masks.shape == (3,) + frame and masks.dtype == bool
    for frame_features, mask in zip(features, masks):
        nearest = np.argmax(np.einsum("kc,chw->khw", centroids, frame_features), axis=0)
        background = (~model.foreground[nearest]).astype(np.float32)
        resized = cv2.resize(background, frame[::-1], interpolation=cv2.INTER_LINEAR)
        np.testing.assert_array_equal(mask, resized > 0.5)
