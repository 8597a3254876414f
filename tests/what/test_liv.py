"""LIV's checkpoint: the CLIP ResNet-50 visual tower taken out of it, anything else refused
naming what it holds (test_encoder.py loads it through the real path)."""

import pytest
import torch

from pocr_bench.what.liv import VISUAL_PREFIXES, LIVResNet50
from pocr_bench.what.weights import WeightsError


def test_the_visual_tower_is_taken_from_under_its_prefix():
    weight = torch.zeros(3)
    for prefix in VISUAL_PREFIXES:
        state = {f"{prefix}conv1.weight": weight, "module.model.transformer.w": weight}
        assert LIVResNet50.visual_state_dict({"liv": state}, "liv.pt") == {"conv1.weight": weight}


@pytest.mark.parametrize(
    "checkpoint,needle",
    [
        ({"model": {}}, "expected a dict with key 'liv', found keys model"),
        ({"liv": [1]}, "checkpoint['liv'] is not a state dict"),
        ({"liv": {"module.model.transformer.w": 1}}, "no 'module.model.visual.*' keys"),
    ],
)
def test_anything_but_a_liv_checkpoint_is_the_wrong_architecture(checkpoint, needle):
    with pytest.raises(WeightsError, match="wrong architecture") as error:
        LIVResNet50.visual_state_dict(checkpoint, "liv.pt")
    assert needle in str(error.value)
