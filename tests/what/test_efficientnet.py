"""EfficientNet-Lite0: its golden embedding and its dense feature maps."""

import pytest
import torch

from pocr_bench.what import build_encoder
from pocr_bench.what.efficientnet import EfficientNetLite0, load_effnet

from .images import batch, golden_image

GOLDEN = {
    2: 0.5966762,
    192: 0.2102835,
    431: 0.06447819,
    608: 0.09489281,
    782: 1.146931,
    897: 4.127119,
    1138: 0.109378,
    1277: 0.214952,
}


GOLDEN_NORM = 13.8998561


def test_effnet_golden_embedding():
    encoder = build_encoder("effnet", device="cpu")
    assert isinstance(encoder, EfficientNetLite0) and encoder is load_effnet("cpu")
    embedding = encoder.encode(golden_image()[None])[0].double()
    assert embedding.shape == (1280,)
    for index, value in GOLDEN.items():
        assert embedding[index].item() == pytest.approx(value, rel=1e-4), index
    assert embedding.norm().item() == pytest.approx(GOLDEN_NORM, rel=1e-4)


def test_effnet_dense_features():
    encoder = load_effnet("cpu")
    images = batch(2)
    assert encoder.dense_features(images).shape == (2, 112, 14, 14)
    assert encoder.dense_features(images, stride=8).shape == (2, 40, 28, 28)
    head = encoder.dense_features(images, stride=32)
    assert head.shape == (2, 1280, 7, 7)
    assert torch.allclose(head.mean(dim=(2, 3)), encoder.encode(images), atol=1e-5)
    with pytest.raises(ValueError):
        encoder.dense_features(images, stride=4)
