"""ResNet-50 encoders: ImageNet-supervised (torchvision) and R3M."""

from __future__ import annotations

from pathlib import Path

from torch import nn

from . import weights as W
from .encoder import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Encoder,
    center_crop,
    normalize,
    register_encoder,
    resize,
    resize_shorter_side,
)


def _resnet50():
    # start-up: looking up any encoder imports every what module; torchvision.models takes seconds
    from torchvision.models import resnet50  # noqa: PLC0415

    return resnet50(weights=None)


@register_encoder
class ImageNetResNet50(Encoder):
    """torchvision ResNet-50 (IMAGENET1K_V1): 224×224 resize, ImageNet mean/std, 2048-d pooled features."""

    name = "imagenet"
    output_dim = 2048
    weights = "imagenet"

    def __init__(self, state_dict=None, path: Path | str = "<state dict>"):
        super().__init__()
        self.net = _resnet50()
        if state_dict is not None:
            W.strict_load(self.net, state_dict, "imagenet", path)
        self.net.fc = nn.Identity()
        self.requires_grad_(False)
        self.eval()

    def preprocess(self, x):
        return normalize(resize(x / 255.0, 224), IMAGENET_MEAN, IMAGENET_STD)

    def embed(self, x):
        return self.net(x)


@register_encoder
class R3MResNet50(Encoder):
    """R3M's ResNet-50: 0..255 input normalised with ImageNet statistics inside, resize 256 +
    centre-crop 224 unless the input already is 224×224, 2048-d pooled features."""

    name = "r3m"
    output_dim = 2048
    weights = "r3m"
    IGNORED = ("lang_enc", "lang_rew")  # R3M's language reward heads, unused for vision

    def __init__(self, checkpoint=None, path: Path | str = "<checkpoint>"):
        super().__init__()
        self.net = _resnet50()
        self.net.fc = nn.Identity()
        if checkpoint is not None:
            W.strict_load(self.net, self.convnet_state_dict(checkpoint, path), "r3m", path)
        self.requires_grad_(False)
        self.eval()

    @classmethod
    def convnet_state_dict(cls, checkpoint, path) -> dict:
        if not isinstance(checkpoint, dict) or "r3m" not in checkpoint:
            keys = describe_keys(checkpoint)
            raise W.wrong_architecture("r3m", path, f"expected a dict with key 'r3m', found keys {keys}")
        state, convnet, unexpected = checkpoint["r3m"], {}, []
        if not isinstance(state, dict):
            raise W.wrong_architecture("r3m", path, "checkpoint['r3m'] is not a state dict")
        for key, value in state.items():
            bare = key[len("module.") :] if key.startswith("module.") else key
            if bare.startswith("convnet."):
                convnet[bare[len("convnet.") :]] = value
            elif not bare.startswith(cls.IGNORED):
                unexpected.append(key)
        if unexpected:
            raise W.wrong_architecture("r3m", path, f"unexpected keys {W.few(unexpected)}")
        if not convnet:
            raise W.wrong_architecture("r3m", path, "no 'module.convnet.*' keys")
        return convnet

    def preprocess(self, x):
        x = x / 255.0
        if tuple(x.shape[-2:]) != (224, 224):
            x = center_crop(resize_shorter_side(x, 256), 224)
        return normalize(x, IMAGENET_MEAN, IMAGENET_STD)

    def embed(self, x):
        return self.net(x)


def describe_keys(obj) -> str:
    if isinstance(obj, dict):
        return W.few(map(str, obj.keys())) or "none"
    return f"none (a {type(obj).__name__})"
