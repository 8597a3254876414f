"""DINOv2 ViT-S/14 dense descriptors, for screening and ROI pooling when its weights are present.

The architecture is timm's ``vit_small_patch14_dinov2``, whose parameter names match the
official ``dinov2_vits14_pretrain.pth`` apart from the checkpoint's ``mask_token`` (used only in
DINOv2's masked training). Images are resized to 224² (16 × 16 patches of 14 pixels) with
ImageNet normalisation; the patch tokens form a (384, 16, 16) feature map.
"""

from __future__ import annotations

import functools

import torch

from . import weights as W
from .encoder import IMAGENET_MEAN, IMAGENET_STD, Encoder, default_device, normalize, resize

TRAINING_ONLY_KEYS = ("mask_token",)


def vit_small_dinov2():
    # start-up: looking up any encoder imports every what module; timm is needed by DINOv2 only
    import timm  # noqa: PLC0415

    return timm.create_model(
        "vit_small_patch14_dinov2", pretrained=False, num_classes=0, img_size=518, dynamic_img_size=True
    )


class DinoV2Small(Encoder):
    name = "dinov2_vits14"
    output_dim = 384
    input_size = 224
    patch = 14

    def __init__(self, state_dict=None, path="<state dict>"):
        super().__init__()
        self.net = vit_small_dinov2()
        if state_dict is not None:
            state = {k: v for k, v in state_dict.items() if k not in TRAINING_ONLY_KEYS}
            W.strict_load(self.net, state, "dinov2_vits14", path)
        self.eval()

    @classmethod
    def from_weights(cls, weights_dir=None) -> "DinoV2Small":
        return cls(
            W.load_checkpoint("dinov2_vits14", weights_dir), W.checkpoint_path("dinov2_vits14", weights_dir)
        )

    def preprocess(self, x):
        return normalize(resize(x / 255.0, self.input_size), IMAGENET_MEAN, IMAGENET_STD)

    def embed(self, x):
        return self.net.forward_features(x)[:, 0]  # the class token

    @torch.no_grad()
    def dense_features(self, images, stride: int = 14) -> torch.Tensor:
        """(N, H, W, 3) uint8 → float32 (N, 384, 16, 16): the patch tokens as a map."""
        side = self.input_size // self.patch
        maps = []
        with self._autocast():
            for x in self._input_batches(images):
                tokens = self.net.forward_features(x)[:, self.net.num_prefix_tokens :]
                maps.append(tokens.transpose(1, 2).reshape(len(x), self.output_dim, side, side).float().cpu())
        return torch.cat(maps) if maps else torch.zeros(0, self.output_dim, side, side)


@functools.lru_cache(maxsize=None)
def _cached(weights_dir: str | None, device: str) -> DinoV2Small:
    return DinoV2Small.from_weights(weights_dir).to(device)


def load_dino(weights_dir=None, device=None) -> DinoV2Small:
    return _cached(None if weights_dir is None else str(weights_dir), str(default_device(device)))
