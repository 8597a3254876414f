"""A method as the learner sees it: what its encoder, segmenter and policy say of it."""

from pocr_bench.bench.methods import get_method
from pocr_bench.learn.method import Method
from pocr_bench.registry import ENCODERS


def test_a_method_s_parts_say_what_it_needs_and_how_it_trains():
    slots = get_method("pocr/sam-liv")
    assert slots.kind.has_slots and slots.frozen_dim == ENCODERS.get("liv").output_dim
    assert slots.weights() == ["liv", "sam_vit_b"] and not slots.reads_ground_truth
    gt = get_method("pocr/gt-effnet")
    assert gt.weights() == [] and gt.reads_ground_truth  # EfficientNet-Lite0's file ships in a package
    ceiling = get_method("state")
    assert ceiling.encoder is None and ceiling.frozen_dim == 0 and not ceiling.reads_ground_truth
    scratch = get_method("scratch")
    assert scratch.encoder is None and scratch.trains_on_pixels and not scratch.recurrent
    assert get_method("liv/rnn").recurrent and not get_method("liv").recurrent


def test_a_learned_what_has_no_frozen_embedding_to_load():
    crops = Method("mine", "slots", "crops", where="gt", policy="crop_slots")
    assert crops.encoder is None and crops.frozen_dim == 0 and crops.weights() == []
    assert crops.trains_on_pixels
