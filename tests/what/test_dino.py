"""DINOv2 descriptors: the official checkpoint layout loads through the real path and is chosen."""

import numpy as np
import pytest
import torch

from pocr_bench.what.dino import DinoV2Small, vit_small_dinov2
from pocr_bench.what.weights import WeightsError
from pocr_bench.where.features import dense_featurizer, descriptor_name


@pytest.fixture(scope="module")
def weights_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("weights")
    torch.manual_seed(0)
    state = vit_small_dinov2().state_dict()
    state["mask_token"] = torch.zeros(1, 384)  # present in the official file, unused at inference
    torch.save(state, root / "dinov2_vits14_pretrain.pth")
    return root


def test_official_layout_loads_and_gives_a_patch_map(weights_dir):
    model = DinoV2Small.from_weights(weights_dir)
    saved = torch.load(weights_dir / "dinov2_vits14_pretrain.pth", weights_only=True)
    torch.testing.assert_close(
        model.net.state_dict()["blocks.3.attn.qkv.weight"], saved["blocks.3.attn.qkv.weight"]
    )
    images = np.random.default_rng(0).integers(0, 255, (2, 128, 128, 3), dtype=np.uint8)
    assert model.dense_features(images).shape == (2, 384, 16, 16)
    assert model.encode(images).shape == (2, 384)


def test_dinov2_is_preferred_when_present(weights_dir, tmp_path):
    assert descriptor_name(8, weights_dir) == "dinov2_vits14"
    assert descriptor_name(8, tmp_path) == "effnet_stride8"
    name, featurize = dense_featurizer(8, weights_dir)
    assert name == "dinov2_vits14" and featurize(np.zeros((1, 64, 64, 3), np.uint8)).shape == (1, 384, 16, 16)


def test_wrong_file_is_one_clear_error(tmp_path):
    torch.save({"blocks.0.weight": torch.zeros(3)}, tmp_path / "dinov2_vits14_pretrain.pth")
    with pytest.raises(WeightsError) as error:
        DinoV2Small.from_weights(tmp_path)
    assert "dinov2_vits14_pretrain.pth" in str(error.value) and "\n" not in str(error.value)
