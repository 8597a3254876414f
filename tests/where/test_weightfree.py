"""The weight-free segmenter's region merge, bit for bit against scikit-image's."""

import numpy as np
from skimage import graph
from skimage.segmentation import felzenszwalb

from pocr_bench.demos.reader import read_demos
from pocr_bench.where.weightfree import merge_similar_regions


def _scikit_image_merge(rgb, labels, threshold):
    rag = graph.rag_mean_color(rgb.astype(np.float64), labels, mode="distance")
    return graph.cut_threshold(labels, rag, threshold, in_place=False)


def test_the_region_merge_gives_scikit_images_labels_on_demo_frames(demos):
    """Bit for bit, numbering included (it orders masks of equal area), at thresholds that merge
    little, the default, and much."""
    _, episodes = read_demos(demos)
    frames = [frame for d in episodes for frame in d.rgb[::4]]
    assert len(frames) >= 6
    merged_counts = set()
    for rgb in frames:
        labels = felzenszwalb(rgb, scale=60, sigma=0.6, min_size=12)
        for threshold in (15.0, 45.0, 100.0):
            ours = merge_similar_regions(rgb, labels, threshold)
            np.testing.assert_array_equal(ours, _scikit_image_merge(rgb, labels, threshold))
            merged_counts.add((labels.max() + 1, ours.max() + 1))
    assert any(after < before for before, after in merged_counts)  # regions did merge


def test_the_region_merge_matches_on_ties_borders_and_the_threshold_itself():
    """Regions of equal area, regions touching the border only diagonally, and colours exactly
    the threshold apart (kept apart: a merge needs a smaller distance)."""
    rng = np.random.default_rng(7)
    for trial in range(40):
        size = rng.integers(4, 24, 2)
        labels = rng.integers(0, rng.integers(2, 9), size)
        if trial % 2:  # blocky regions of equal area
            labels = np.kron(rng.permutation(16).reshape(4, 4) % rng.integers(2, 16), np.ones((3, 3), int))
        labels = np.unique(labels, return_inverse=True)[1].reshape(labels.shape)
        palette = rng.choice([0.0, 45.0, 44.0, 46.0, 90.0], (labels.max() + 1, 3))
        palette[:, 1:] = rng.choice([0.0, 3.0], (labels.max() + 1, 2)) if trial % 3 else 0.0
        rgb = palette[labels].astype(np.uint8)
        for threshold in (45.0, 20.0):
            np.testing.assert_array_equal(
                merge_similar_regions(rgb, labels, threshold), _scikit_image_merge(rgb, labels, threshold)
            )
