"""A segmenter that needs no weights: Felzenszwalb's graph segmentation with region merging.

The offline stand-in for SAM here. Felzenszwalb over-segments; adjacent regions whose mean
colours are close are then merged on the region adjacency graph, so a uniformly coloured object
becomes one mask while the table, of a different colour, stays apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..registry import SEGMENTERS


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
        from skimage import graph
        from skimage.segmentation import felzenszwalb

        c = self.config
        labels = felzenszwalb(rgb, scale=c.scale, sigma=c.sigma, min_size=c.min_size)
        if c.merge_threshold > 0 and labels.max() > 0:
            rag = graph.rag_mean_color(rgb.astype(np.float64), labels, mode="distance")
            labels = graph.cut_threshold(labels, rag, c.merge_threshold, in_place=False)
        ids, areas = np.unique(labels, return_counts=True)
        ids = ids[areas >= c.min_area]
        ids = ids[np.argsort(-areas[areas >= c.min_area], kind="stable")]
        return labels[None] == ids[:, None, None]
