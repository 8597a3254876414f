"""Ground-truth masks from the simulator's segmentation: one per object."""

from __future__ import annotations

import numpy as np

from ..registry import SEGMENTERS


@SEGMENTERS.register("gt", weights=None, proposes_background=False, oracle=True)
class GroundTruthSegmenter:
    name = "gt"

    def __init__(self, robot_id: int | None = None, include_robot: bool = True):
        # The robot is an object with a slot of its own by default, as in the paper's figures.
        self.robot_id = robot_id
        self.include_robot = include_robot

    @classmethod
    def from_config(cls, config, robot_id: int | None = None, weights_dir=None) -> "GroundTruthSegmenter":
        return cls(robot_id, config.include_robot)

    def propose(self, rgb: np.ndarray, seg: np.ndarray) -> np.ndarray:
        ids = [i for i in np.unique(seg) if i != 0 and (self.include_robot or i != self.robot_id)]
        if not ids:
            return np.zeros((0,) + seg.shape, dtype=bool)
        return seg[None] == np.array(ids)[:, None, None]
