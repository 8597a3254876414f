"""The dense descriptor: EfficientNet-Lite0's map (of its 224² input) at the asked stride, unless
DINOv2 is present (test_dino.py covers that side)."""

import numpy as np

from pocr_bench.where.features import dense_featurizer, descriptor_name, descriptor_weights


def test_without_dinov2_the_descriptor_is_efficientnet_s_map_at_the_stride(tmp_path):
    assert (
        descriptor_name(8, tmp_path) == "effnet_stride8"
        and descriptor_name(16, tmp_path) == "effnet_stride16"
    )
    assert (
        descriptor_weights("effnet_stride16") == "effnet"
        and descriptor_weights("dinov2_vits14") == "dinov2_vits14"
    )
    name, featurize = dense_featurizer(16, tmp_path, "cpu")
    features = featurize(np.zeros((2, 64, 64, 3), np.uint8))
    assert name == "effnet_stride16" and features.shape == (2, 112, 14, 14) and features.dtype == np.float32
