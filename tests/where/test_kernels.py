"""The compiled mask statistics against plain numpy written from their definition."""

import numpy as np
import pytest

from pocr_bench.where.kernels import mask_statistics

from .masks import SHAPES, random_masks


@pytest.mark.parametrize("shape", SHAPES)
def test_mask_statistics_count_pixels_background_and_boxes(shape):
    rng = np.random.default_rng(sum(shape))
    masks = random_masks(rng, 12, shape)
    background = rng.random(shape) < 0.4
    area, on_background, boxes = mask_statistics(masks, background)
    assert area.tolist() == masks.sum((1, 2)).tolist()
    assert on_background.tolist() == (masks & background).sum((1, 2)).tolist()
    for mask, box in zip(masks, boxes):
        ys, xs = np.nonzero(mask)
        expected = [ys.min(), ys.max() + 1, xs.min(), xs.max() + 1] if len(ys) else [0, 0, 0, 0]
        assert box.tolist() == expected
    assert mask_statistics(masks)[1].tolist() == [0] * len(masks)  # no background given
