"""Ground-truth masks: one per object of the simulator's segmentation, the robot's if asked."""

from types import SimpleNamespace

import numpy as np

from pocr_bench.registry import SEGMENTERS
from pocr_bench.where.gt import GroundTruthSegmenter


def test_one_mask_per_object_in_id_order_the_background_left_out():
    seg = np.array([[0, 3, 3], [1, 1, 0], [2, 0, 3]])
    masks = GroundTruthSegmenter(robot_id=3).propose(None, seg)
    assert masks.dtype == bool and masks.shape == (3, 3, 3)
    for mask, object_id in zip(masks, (1, 2, 3)):
        np.testing.assert_array_equal(mask, seg == object_id)
    without_robot = GroundTruthSegmenter(robot_id=3, include_robot=False).propose(None, seg)
    assert len(without_robot) == 2 and not (without_robot & (seg == 3)).any()
    assert GroundTruthSegmenter().propose(None, np.zeros((4, 5), int)).shape == (0, 4, 5)


def test_the_configuration_says_whether_the_robot_has_a_slot():
    segmenter = GroundTruthSegmenter.from_config(SimpleNamespace(include_robot=False), robot_id=7)
    assert (segmenter.robot_id, segmenter.include_robot) == (7, False)
    entry = SEGMENTERS.get("gt")
    assert entry.target is GroundTruthSegmenter and entry.oracle and not entry.proposes_background
