"""Segment Anything through the real checkpoint path, with random weights on a tiny image."""

import dataclasses
import inspect

import numpy as np
import pytest
import torch
from segment_anything import SamAutomaticMaskGenerator, sam_model_registry

from pocr_bench.errors import UsageError
from pocr_bench.what import weights as W
from pocr_bench.where.sam import SamConfig, SamSegmenter


def test_config_exposes_every_generator_parameter():
    signature = inspect.signature(SamAutomaticMaskGenerator.__init__).parameters
    generator = {k: p.default for k, p in signature.items() if k not in ("self", "model")}
    kwargs = SamConfig().generator_kwargs()
    assert kwargs == generator
    assert {f.name for f in dataclasses.fields(SamConfig)} == set(generator) | {"variant", "device"}


def test_config_rejects_bad_values():
    with pytest.raises(UsageError, match="vit_b"):
        SamConfig(variant="vit_s")
    with pytest.raises(UsageError):
        SamConfig(output_mode="polygons")
    with pytest.raises(UsageError):
        SamConfig(points_per_side=None)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(W.WeightsError) as error:
        SamSegmenter(SamConfig(variant="vit_l"), weights_dir=tmp_path)
    message = str(error.value)
    assert "\n" not in message and str(tmp_path / "sam_vit_l_0b3195.pth") in message and "missing" in message


def test_wrong_architecture(tmp_path):
    torch.save(
        {"image_encoder.patch_embed.proj.weight": torch.zeros(768, 3, 16, 16)},
        tmp_path / "sam_vit_b_01ec64.pth",
    )
    with pytest.raises(W.WeightsError, match="wrong architecture"):
        SamSegmenter(SamConfig(), weights_dir=tmp_path)


@pytest.mark.slow
def test_propose_end_to_end_with_random_weights(tmp_path):
    torch.manual_seed(0)
    torch.save(sam_model_registry["vit_b"]().state_dict(), tmp_path / "sam_vit_b_01ec64.pth")
    config = SamConfig(
        variant="vit_b", device="cpu", points_per_side=2, pred_iou_thresh=0.0, stability_score_thresh=0.0
    )
    segmenter = SamSegmenter(config, weights_dir=tmp_path)

    y, x = np.mgrid[0:64, 0:64]
    rgb = np.stack([x * 4, y * 4, np.full_like(x, 90)], -1).astype(np.uint8)
    rgb[16:40, 20:44] = (220, 30, 30)
    masks = segmenter.propose(rgb)
    assert masks.dtype == bool and masks.ndim == 3 and masks.shape[1:] == (64, 64)
    assert len(masks) > 0
    areas = masks.reshape(len(masks), -1).sum(1)
    assert (np.diff(areas) <= 0).all()  # largest first
