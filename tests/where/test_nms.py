"""Non-maximum suppression of the proposals: what is kept, and why each other mask is dropped."""

import numpy as np
import pytest

from pocr_bench.where.nms import greedy_nms, suppress

from .masks import SHAPES, disc, random_masks


def test_nms_keeps_largest_foreground_first_and_drops_overlaps_and_background():
    shape = (40, 40)
    big = disc(shape, 20, 20, 10)
    inside = disc(shape, 20, 20, 5)  # mostly covered by big
    apart = disc(shape, 5, 5, 3)
    table = np.zeros(shape, bool)
    table[30:] = True  # a background band
    on_table = np.zeros(shape, bool)
    on_table[32:38, 5:30] = True
    masks = np.stack([inside, apart, big, on_table])
    assert greedy_nms(masks, table, 0.3, 0.5) == [2, 1]
    assert greedy_nms(masks, None, 1.0, 1.0) == [2, 3, 0, 1]  # nothing suppressed: area order
    assert greedy_nms(masks, None, 0.3, 1.0) == [2, 3, 1]  # the covered disc goes
    assert greedy_nms(masks, None, 0.3, 1.0, min_area=200) == [2]
    assert greedy_nms(masks[:0]) == []


def test_nms_says_why_each_mask_was_dropped():
    shape = (40, 40)
    table = np.zeros(shape, bool)
    table[30:] = True
    on_table = np.zeros(shape, bool)
    on_table[32:38, 5:30] = True
    tiny = np.zeros(shape, bool)
    tiny[2, 2] = True
    masks = np.stack([disc(shape, 20, 20, 5), disc(shape, 20, 20, 10), on_table, tiny])
    result = suppress(masks, table, 0.3, 0.5, min_area=3)
    assert (result.kept, result.screened, result.suppressed, result.too_small) == ([1], [2], [0], [3])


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
    masks = random_masks(rng, 25, shape)
    background = rng.random(shape) < 0.3
    for thresholds in ((0.3, 0.5, 8), (0.1, 0.2, 1), (1.0, 1.0, 0)):
        result = suppress(masks, background, *thresholds)
        found = (result.kept, result.screened, result.suppressed, result.too_small)
        assert found == _greedy_reference(masks, background, *thresholds)
