"""LIV's vision encoder: the CLIP RN50 visual tower (ModifiedResNet with attention pooling), 1024-d.

The official checkpoint is ``{"liv": state_dict}`` saved from a DataParallel-wrapped LIV whose
CLIP model is ``module.model``; only ``module.model.visual.*`` is used, the text tower and the
rest are ignored. Input convention: 0..1 images, resize the shorter side to 224, centre-crop 224,
CLIP normalisation.
"""

from __future__ import annotations

from pathlib import Path

from torch import nn

from . import weights as W
from .encoder import Encoder, center_crop, normalize, register_encoder, resize_shorter_side
from .resnet import describe_keys

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
VISUAL_PREFIXES = ("module.model.visual.", "model.visual.")


def clip_rn50_visual() -> nn.Module:
    """An untrained CLIP RN50 visual tower with OpenAI's parameter names."""
    # start-up: looking up any encoder imports every what module; open_clip is needed by LIV only
    from open_clip.modified_resnet import ModifiedResNet  # noqa: PLC0415

    # CLIP RN50: layers (3, 4, 6, 3), width 64, 32 attention heads (width * 32 // 64), 1024-d output.
    return ModifiedResNet(layers=[3, 4, 6, 3], output_dim=1024, heads=32, image_size=224, width=64)


@register_encoder
class LIVResNet50(Encoder):
    name = "liv"
    output_dim = 1024
    weights = "liv"

    def __init__(self, checkpoint=None, path: Path | str = "<checkpoint>"):
        super().__init__()
        self.net = clip_rn50_visual()
        if checkpoint is not None:
            W.strict_load(self.net, self.visual_state_dict(checkpoint, path), "liv", path)
        self.requires_grad_(False)
        self.eval()

    @staticmethod
    def visual_state_dict(checkpoint, path) -> dict:
        if not isinstance(checkpoint, dict) or "liv" not in checkpoint:
            raise W.wrong_architecture(
                "liv", path, f"expected a dict with key 'liv', found keys {describe_keys(checkpoint)}"
            )
        state = checkpoint["liv"]
        if not isinstance(state, dict):
            raise W.wrong_architecture("liv", path, "checkpoint['liv'] is not a state dict")
        for prefix in VISUAL_PREFIXES:
            visual = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
            if visual:
                return visual
        raise W.wrong_architecture(
            "liv", path, f"no 'module.model.visual.*' keys; found {describe_keys(state)}"
        )

    def preprocess(self, x):
        x = center_crop(resize_shorter_side(x / 255.0, 224), 224)
        return normalize(x, CLIP_MEAN, CLIP_STD)

    def embed(self, x):
        return self.net(x)
