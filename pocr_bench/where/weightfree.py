"""A segmenter that needs no weights: Felzenszwalb's graph segmentation with region merging.

The offline stand-in for SAM here. Felzenszwalb over-segments; adjacent regions whose mean
colours are close are then merged on the region adjacency graph, so a uniformly coloured object
becomes one mask while the table, of a different colour, stays apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..registry import SEGMENTERS

# The 3 x 3 neighbourhood (8-connectivity), in C order: the centre is offset 4.
_NEIGHBOURHOOD = [(dy, dx) for dy in range(3) for dx in range(3)]
_CENTRE = 4


@dataclass(frozen=True)
class FelzenszwalbConfig:
    scale: float = 60.0
    sigma: float = 0.6
    min_size: int = 12
    # Mean-colour distance (0..255 RGB) below which neighbouring regions merge. A sweep over
    # scale 30..120, threshold 15..100 and sigma 0.3..0.9 on four tasks: FG-ARI rises with the
    # threshold up to ~65 as the robot's parts merge, but objects then merge into the gripper
    # holding them and binding accuracy falls; 45 balances the two (see README).
    merge_threshold: float = 45.0
    min_area: int = 6


@SEGMENTERS.register("felzenszwalb", weights=None, proposes_background=True)
class FelzenszwalbSegmenter:
    name = "felzenszwalb"

    def __init__(self, config: FelzenszwalbConfig | None = None):
        self.config = config or FelzenszwalbConfig()

    @classmethod
    def from_config(cls, config, robot_id: int | None = None, weights_dir=None) -> "FelzenszwalbSegmenter":
        return cls()

    def propose(self, rgb: np.ndarray, seg: np.ndarray | None = None) -> np.ndarray:
        # start-up: a configuration's check imports every where module; scikit-image only here
        from skimage.segmentation import felzenszwalb  # noqa: PLC0415

        c = self.config
        labels = felzenszwalb(rgb, scale=c.scale, sigma=c.sigma, min_size=c.min_size)
        if c.merge_threshold > 0 and labels.max() > 0:
            labels = merge_similar_regions(rgb, labels, c.merge_threshold)
        ids, areas = np.unique(labels, return_counts=True)
        ids = ids[areas >= c.min_area]
        ids = ids[np.argsort(-areas[areas >= c.min_area], kind="stable")]
        return labels[None] == ids[:, None, None]


def merge_similar_regions(rgb: np.ndarray, labels: np.ndarray, threshold: float) -> np.ndarray:
    """Regions joined wherever a chain of 8-connected neighbours runs between them whose mean
    colours differ by less than ``threshold`` (Euclidean, 0..255 RGB).

    The labels scikit-image's ``cut_threshold(labels, rag_mean_color(rgb, labels), threshold)``
    gives, numbering included, in array operations: its graph is built by a Python callback per
    pixel, 85 % of a frame's segmentation. A merged region's number is the order in which that
    graph first meets one of its regions (scanning the pixels in C order, each one's neighbourhood
    in C order, the edge-replicated border included), which decides the order of masks of equal
    area. ``labels``: at least two regions, numbered from 0."""
    height, width = labels.shape
    padded = np.pad(labels, 1, mode="edge")
    around = np.stack([padded[dy : dy + height, dx : dx + width] for dy, dx in _NEIGHBOURHOOD], -1)
    around = around.reshape(-1, len(_NEIGHBOURHOOD))
    centre = around[:, _CENTRE]
    differs = around != centre[:, None]
    # The order regions enter the graph: a pixel's own region first, on its first differing
    # neighbour, then each differing neighbour's.
    met = np.concatenate([centre[:, None], around], 1)[np.concatenate([differs.any(1)[:, None], differs], 1)]
    regions, first = np.unique(met, return_index=True)
    entry_order = regions[np.argsort(first, kind="stable")]

    count = labels.max() + 1
    pixels = np.bincount(labels.ravel(), minlength=count).astype(np.float64)
    colour = rgb.reshape(-1, 3).astype(np.float64)
    totals = np.stack([np.bincount(labels.ravel(), colour[:, c], minlength=count) for c in range(3)], 1)
    mean = totals / np.maximum(pixels, 1)[:, None]

    one, other = np.repeat(centre, differs.sum(1)).astype(np.int64), around[differs].astype(np.int64)
    keys = np.unique(np.minimum(one, other) * count + np.maximum(one, other))  # each edge once
    pairs = np.stack([keys // count, keys % count], 1)
    difference = mean[pairs[:, 0]] - mean[pairs[:, 1]]
    distance = np.sqrt((difference * difference).sum(1))
    # Where rounding could decide the comparison, the distance as scikit-image computes it.
    near = np.flatnonzero(np.abs(distance - threshold) <= 1e-9 * max(threshold, 1.0))
    distance[near] = [np.linalg.norm(difference[i]) for i in near]
    kept = pairs[distance < threshold]

    graph = coo_matrix((np.ones(len(kept)), (kept[:, 0], kept[:, 1])), shape=(count, count))
    _, component = connected_components(graph, directed=False)
    # Components numbered by the graph's entry order, as networkx's connected_components yields them.
    firsts = component[entry_order]
    _, first_seen = np.unique(firsts, return_index=True)
    renumber = np.empty(component.max() + 1, dtype=labels.dtype)
    renumber[firsts[np.sort(first_seen)]] = np.arange(len(first_seen), dtype=labels.dtype)
    merged = np.arange(count, dtype=labels.dtype)
    merged[entry_order] = renumber[component[entry_order]]
    return merged[labels]
