"""Slot binding: descriptors pooled over masks, masks to slots by their features and tracked
positions, and the slots' locations."""

import numpy as np
import pytest

from pocr_bench.where.binding import SlotBinder, describe, location_features, roi_pool

from .masks import disc, random_masks


def _scene(rng, positions, colours, shape=(48, 48)):
    rgb = np.full(shape + (3,), 120, np.uint8)
    masks = []
    for (cy, cx), colour in zip(positions, colours):
        m = disc(shape, cy, cx, 5)
        rgb[m] = colour
        masks.append(m)
    rgb = np.clip(rgb + rng.normal(0, 3, rgb.shape), 0, 255).astype(np.uint8)
    return rgb, np.stack(masks)


def _colour_features(images):
    """A stand-in dense featurizer: per-cell mean colour, enough to tell discs apart."""
    x = images.astype(np.float32).reshape(len(images), 12, 4, 12, 4, 3).mean((2, 4))
    return np.concatenate([x, 255 - x], axis=-1).transpose(0, 3, 1, 2)


def test_binding_recovers_a_permutation_under_noise_and_occlusion():
    rng = np.random.default_rng(1)
    colours = [(220, 30, 30), (30, 200, 40), (40, 60, 220), (230, 220, 40)]
    ref_rgb, ref_masks = _scene(rng, [(10, 10), (10, 36), (36, 10), (36, 36)], colours)
    ref_features = roi_pool(_colour_features(ref_rgb[None])[0], ref_masks)
    binder = SlotBinder(ref_features, num_slots=6)
    for trial in range(10):
        order = rng.permutation(4)
        positions = [(int(rng.integers(8, 40)), int(rng.integers(8, 40))) for _ in range(4)]
        rgb, masks = _scene(rng, positions, [colours[i] for i in order])
        masks = masks.copy()
        masks[0, : masks.shape[1] // 2 + positions[0][0] - 2] = False  # half hide the first disc
        features = roi_pool(_colour_features(rgb[None])[0], masks)
        result = binder.bind(masks, features)
        for candidate, slot in enumerate(order):
            if masks[candidate].any():
                assert result.assignment[slot] == candidate, (trial, order, result.assignment)
        assert not result.valid[4:].any()  # slots without a reference stay empty


def test_tracking_keeps_identical_objects_in_their_slots():
    rng = np.random.default_rng(2)
    same = [(200, 40, 40), (200, 40, 40)]
    rgb, masks = _scene(rng, [(12, 12), (12, 36)], same)
    binder = SlotBinder(roi_pool(_colour_features(rgb[None])[0], masks), num_slots=2, position_weight=1.0)
    previous = binder.bind(masks, roi_pool(_colour_features(rgb[None])[0], masks))
    for step in range(1, 6):  # the two look-alikes drift; their order in the proposals flips
        rgb, masks = _scene(rng, [(12 + 2 * step, 36), (12 + 2 * step, 12)], same)
        previous = binder.bind(masks, roi_pool(_colour_features(rgb[None])[0], masks), previous)
        assert list(previous.assignment) == [1, 0]


def test_location_features():
    masks = np.zeros((3, 10, 20), bool)
    masks[0, 2:4, 5:10] = True
    bbox = location_features(masks, np.array([True, False, False]), "bbox")
    np.testing.assert_allclose(bbox[0], [5 / 20, 2 / 10, 10 / 20, 4 / 10])
    assert not bbox[1:].any()
    centroid = location_features(masks, np.array([True, False, False]), "centroid")
    np.testing.assert_allclose(centroid[0], [7.5 / 20, 3 / 10])  # pixel centres
    assert location_features(masks, np.ones(3, bool), "none").shape == (3, 0)
    with pytest.raises(ValueError):
        location_features(masks, np.ones(3, bool), "polygon")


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
    masks = random_masks(rng, 10, shape)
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


def test_binding_costs_are_cosine_distance_plus_the_tracked_slots_position_term():
    rng = np.random.default_rng(3)
    reference = rng.normal(size=(4, 8)).astype(np.float32)
    binder = SlotBinder(reference, num_slots=6, position_weight=0.3)  # slots 4 and 5 have no reference
    masks = random_masks(rng, 5, (32, 40))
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
    rng = np.random.default_rng(4)
    masks = random_masks(rng, 8, (24, 24))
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
