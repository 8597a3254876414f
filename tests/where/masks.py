"""Random masks for the where tests: blobs of random size and place."""

import numpy as np


def random_masks(rng, count, shape):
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


def disc(shape, cy, cx, r):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
