"""The ResNet-50 encoders' checkpoints: R3M's convnet taken out of its training state, anything
else refused naming what it holds (test_encoder.py loads both through the real path)."""

import pytest
import torch

from pocr_bench.what.resnet import R3MResNet50, describe_keys
from pocr_bench.what.weights import WeightsError


def test_r3m_s_convnet_is_its_module_convnet_keys_and_its_language_heads_are_left_out():
    weight = torch.zeros(2)
    checkpoint = {
        "r3m": {"module.convnet.conv1.weight": weight, "convnet.fc.bias": weight, "module.lang_enc.w": weight}
    }
    assert R3MResNet50.convnet_state_dict(checkpoint, "r3m.pt") == {"conv1.weight": weight, "fc.bias": weight}


@pytest.mark.parametrize(
    "checkpoint,needle",
    [
        ([1, 2], "found keys none (a list)"),
        ({"state_dict": {}}, "found keys state_dict"),
        ({"r3m": 3}, "checkpoint['r3m'] is not a state dict"),
        ({"r3m": {"module.convnet.a": 1, "module.head.b": 2}}, "unexpected keys module.head.b"),
        ({"r3m": {"module.lang_rew.a": 1}}, "no 'module.convnet.*' keys"),
    ],
)
def test_anything_but_an_r3m_checkpoint_is_the_wrong_architecture(checkpoint, needle):
    with pytest.raises(WeightsError, match="wrong architecture") as error:
        R3MResNet50.convnet_state_dict(checkpoint, "r3m.pt")
    assert needle in str(error.value) and "r3m.pt" in str(error.value)


def test_keys_are_described_briefly():
    assert describe_keys({}) == "none" and describe_keys(None) == "none (a NoneType)"
    assert "a" in describe_keys({"a": 1, "b": 2})
