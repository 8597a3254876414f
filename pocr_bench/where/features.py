"""The dense descriptor behind screening and ROI pooling: DINOv2 when present, else EfficientNet.

DINOv2 ViT-S/14 (what the screening method was designed around) is used when its official
checkpoint is in the weights folder; otherwise the embedded EfficientNet-Lite0's stride-8 map.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..what import weights


def descriptor_name(feature_stride: int = 8, weights_dir=None) -> str:
    if all(p.is_file() for p in weights.paths("dinov2_vits14", weights_dir)):
        return "dinov2_vits14"
    return f"effnet_stride{feature_stride}"


def descriptor_weights(descriptor: str) -> str:
    """The weights entry whose network computes ``descriptor``'s features."""
    return "dinov2_vits14" if descriptor == "dinov2_vits14" else "effnet"


def dense_featurizer(
    feature_stride: int = 8, weights_dir=None, device=None
) -> tuple[str, Callable[[np.ndarray], np.ndarray]]:
    """(name, featurize) where featurize maps (N, H, W, 3) uint8 to (N, C, h, w) float32, running
    on ``device`` (default: CUDA when present). The name keys what is fitted on the features
    (screening), so it names a device other than the CPU: a GPU's sums differ."""
    # start-up: every where module is imported to list the segmenters; torch loads only to compute
    from ..what.encoder import default_device  # noqa: PLC0415

    device = default_device(device)
    descriptor = descriptor_name(feature_stride, weights_dir)
    name = descriptor if device.type == "cpu" else f"{descriptor}-{device}"
    if descriptor == "dinov2_vits14":
        from ..what.dino import load_dino  # noqa: PLC0415 (start-up: as above)

        model = load_dino(weights_dir, device)
        return name, lambda images: model.dense_features(images).numpy()
    from ..what.efficientnet import load_effnet  # noqa: PLC0415 (start-up: as above)

    model = load_effnet(device)
    return name, lambda images: model.dense_features(images, stride=feature_stride).cpu().numpy()
