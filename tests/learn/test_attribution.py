"""Failure attribution on planted cases: a missing object, swapped slots, a perturbed action."""

from types import SimpleNamespace

import numpy as np
import pytest

from pocr_bench.learn.attribution import (
    BINDING_ERROR,
    POLICY_ERROR,
    SEGMENTATION_MISS,
    attribute_failure,
    reference_slot_objects,
    task_relevant_objects,
)
from pocr_bench.learn.evaluate import SlotTruth
from pocr_bench.where.metrics import slot_errors

from ..planted import slot_masks_for

SHAPE = (48, 48)
NAMES = {1: "cube", 2: "bowl", 3: "robot"}


def _scene():
    seg = np.zeros(SHAPE, np.int32)
    seg[30:40, 5:15] = 1
    seg[30:42, 28:44] = 2
    seg[2:10, 20:30] = 3
    return seg


def _slots(seg, order):
    return slot_masks_for(seg, order, 5)


SEG = _scene()
REFERENCE = _slots(SEG, (1, 2, 3))
SLOT_OBJECTS = reference_slot_objects(REFERENCE, SEG, 5)
ACTIONS = [np.array([0.5, 0.1 * t, 0.2, 1, 0, 0, 0, t % 2], np.float32) for t in range(4)]


def _attribute(orders, predicted=ACTIONS, expert=ACTIONS, relevant=(1, 2), segs=None):
    segs = segs or [SEG] * len(orders)
    errors = [slot_errors(s, _slots(s, o), SLOT_OBJECTS, list(relevant)) for s, o in zip(segs, orders)]
    return attribute_failure(errors, NAMES, predicted, expert)


def test_reference_slots_name_the_objects_they_cover():
    assert SLOT_OBJECTS.tolist() == [1, 2, 3, 0, 0]


def test_an_object_removed_from_the_masks_is_a_segmentation_miss_at_that_step():
    result = _attribute([(1, 2, 3), (1, 2, 3), (0, 2, 3), (0, 2, 3)])
    assert (result.kind, result.step, result.object) == (SEGMENTATION_MISS, 2, "cube")
    assert "cube is in no slot" in result.detail


def test_two_swapped_slots_are_a_binding_error_at_the_swap():
    result = _attribute([(1, 2, 3), (2, 1, 3), (1, 2, 3), (1, 2, 3)])
    assert (result.kind, result.step) == (BINDING_ERROR, 1)
    assert result.object in ("cube", "bowl") and "reference slot" in result.detail


def test_a_perturbed_action_with_a_correct_representation_is_a_policy_error_at_that_step():
    perturbed = [a.copy() for a in ACTIONS]
    perturbed[2][:3] += (0.0, 0.08, 0.0)
    result = _attribute([(1, 2, 3)] * 4, predicted=perturbed)
    assert (result.kind, result.step, result.object) == (POLICY_ERROR, 2, None)
    gripper_flipped = [a.copy() for a in ACTIONS]
    gripper_flipped[3][7] = 1 - gripper_flipped[3][7]
    assert _attribute([(1, 2, 3)] * 4, predicted=gripper_flipped).step == 3
    assert _attribute([(1, 2, 3)] * 4, expert=None).step is None


def test_only_task_relevant_and_visible_objects_count():
    swapped_irrelevant = _attribute([(1, 3, 2)] * 4, relevant=(1,))
    assert swapped_irrelevant.kind == POLICY_ERROR
    hidden = SEG.copy()
    hidden[hidden == 1] = 0  # the cube is out of view: an empty slot is no miss
    result = _attribute([(1, 2, 3), (0, 2, 3)], segs=[SEG, hidden], predicted=ACTIONS[:2], expert=ACTIONS[:2])
    assert result.kind == POLICY_ERROR


def test_a_miss_outranks_a_binding_error_in_the_same_frame():
    errors = slot_errors(SEG, _slots(SEG, (0, 1, 3)), SLOT_OBJECTS, [1, 2])
    assert [(e.kind, e.object_id) for e in errors] == [(SEGMENTATION_MISS, 2), (BINDING_ERROR, 1)]


def test_segchecks_threshold_counts_any_overlap_as_held():
    partial = _slots(SEG, (1, 2, 3))
    partial[0, 30:40, 6:15] = False  # 10 % of the cube left
    assert slot_errors(SEG, partial, SLOT_OBJECTS, [1], min_iou=0.0) == []
    partial[0] = False
    assert [e.kind for e in slot_errors(SEG, partial, SLOT_OBJECTS, [1], min_iou=0.0)] == [SEGMENTATION_MISS]


def test_a_partial_mask_below_the_iou_threshold_is_a_miss():
    partial = _slots(SEG, (1, 2, 3))
    partial[0, 30:40, 9:15] = False  # 40 % of the cube left
    assert slot_errors(SEG, partial, SLOT_OBJECTS, [1], min_iou=0.5)[0].kind == SEGMENTATION_MISS
    assert slot_errors(SEG, partial, SLOT_OBJECTS, [1], min_iou=0.3) == []


@pytest.mark.parametrize(
    "task, relevant",
    [
        ("pick_up_cup", ["target_cup"]),
        ("phone_on_base", ["phone_base", "phone"]),
        ("pick_up_cup_novel_distractors", ["target_cup"]),
    ],
)
def test_task_relevant_objects_come_from_success_and_expert(task, relevant):
    assert task_relevant_objects(task) == relevant


def test_reference_slots_are_named_in_the_rollout_task_s_ids():
    """The reference frame is a training demo's, numbered as the training task numbers its
    objects; a variant numbers them otherwise (with the carrot and the banana, pick_up_cup's robot
    is 5 and 3 is the carrot), so the slots' objects are carried over by name."""
    seg = np.zeros((32, 32), np.int64)
    seg[4:10, 4:10], seg[4:10, 20:26], seg[20:30, 10:20] = 1, 2, 3
    pipeline = SimpleNamespace(
        num_slots=4, reference_masks=slot_masks_for(seg, (1, 2, 3), 4), reference_seg=seg
    )
    training = {1: "target_cup", 2: "distractor_cup", 3: "robot"}
    observer = SimpleNamespace(representation=SimpleNamespace(pipeline=pipeline, objects=training))
    novel = {1: "target_cup", 2: "distractor_cup", 3: "carrot", 4: "banana", 5: "robot"}
    env = SimpleNamespace(task="pick_up_cup_novel_distractors", objects=novel)
    truth = SlotTruth.of(env, observer)
    assert list(truth.slot_objects) == [1, 2, 5, 0]
    assert truth.relevant_ids == [1]
