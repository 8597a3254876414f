"""Images for the encoder tests: random batches, and a smooth golden frame with a red box."""

import numpy as np


def batch(n=2, h=64, w=80, seed=0):
    return np.random.default_rng(seed).integers(0, 256, size=(n, h, w, 3), dtype=np.uint8)


def golden_image():
    h, w = 96, 128
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    image = np.stack([255 * x / (w - 1), 255 * y / (h - 1), 128 + 64 * np.sin(x / 9.0) * np.cos(y / 7.0)], -1)
    image[30:60, 50:90] = (230, 20, 20)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)
