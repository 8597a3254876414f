"""EfficientNet-Lite0 (ImageNet-1k), the embedded default encoder: 1280-d pooled features.

Input convention: resize to 224×224, scale to 0..1, normalise with mean = std = 0.5 (so inputs
lie in -1..1). The network's "same" padding is fixed for 224×224 inputs, so every image is
resized to exactly that.

`dense_features` gives a spatial feature map of the same preprocessed image, for foreground
screening and ROI pooling:

- stride 16 (default): output of block 10, the last block of stage 5, 112 channels, 14×14;
- stride 8: output of block 4, the last block of stage 3, 40 channels, 28×28;
- stride 32: the head (`extract_features`), 1280 channels, 7×7 (what `encode` pools).

Each map covers the whole input resized to 224×224, so pixel (y, x) of an H×W image falls in
cell (y * h / H, x * w / W).
"""

from __future__ import annotations

import functools

import torch
from efficientnet_lite_pytorch import EfficientNet
from torch.nn.utils.fusion import fuse_conv_bn_eval

from . import weights as W
from .encoder import Encoder, Numerics, default_device, normalize, register_encoder, resize

DENSE_BLOCKS = {8: (4, 40), 16: (10, 112)}  # stride → (index of the last block at it, channels)


@register_encoder
class EfficientNetLite0(Encoder):
    name = "effnet"
    output_dim = 1280
    weights = "effnet"  # embedded: the file ships inside a Python package, nothing to download
    input_size = 224
    folds_batchnorm = True

    def __init__(self, state_dict=None, path="<state dict>"):
        super().__init__()

        self.net = EfficientNet.from_name("efficientnet-lite0")
        if state_dict is not None:
            W.strict_load(self.net, state_dict, "effnet", path)
        # In-place ReLU6: the same numbers, one tensor less per activation (faster on a CPU).
        for module in self.net.modules():
            if isinstance(module, torch.nn.ReLU6):
                module.inplace = True
        self.requires_grad_(False)
        self.eval()

    @classmethod
    def from_weights(cls, weights_dir=None) -> "EfficientNetLite0":
        return cls(W.load_checkpoint("effnet"), W.checkpoint_path("effnet"))  # embedded: no weights folder

    @classmethod
    def build(cls, weights_dir=None, device=None, numerics: Numerics = Numerics()) -> "EfficientNetLite0":
        return load_effnet(device, numerics)  # shared per process, device and numerics

    def preprocess(self, x):
        return normalize(resize(x / 255.0, self.input_size), (0.5, 0.5, 0.5), (0.5, 0.5, 0.5))

    def embed(self, x):
        return self.net.extract_features(x).mean(dim=(2, 3))

    def fold_batchnorm(self) -> None:
        net = self.net
        pairs = [(net, "_conv_stem", "_bn0"), (net, "_conv_head", "_bn1")]
        for block in net._blocks:
            if hasattr(block, "_expand_conv"):
                pairs.append((block, "_expand_conv", "_bn0"))
            pairs += [(block, "_depthwise_conv", "_bn1"), (block, "_project_conv", "_bn2")]
        for owner, conv, norm in pairs:
            setattr(owner, conv, fuse_conv_bn_eval(getattr(owner, conv), getattr(owner, norm)))
            setattr(owner, norm, torch.nn.Identity())

    def _stem(self, x):
        net = self.net
        return net._swish(net._bn0(net._conv_stem(x)))

    @torch.no_grad()
    def dense_features(self, images, stride: int = 16) -> torch.Tensor:
        """(N, H, W, 3) uint8 → float32 (N, C, 224 / stride, 224 / stride) on the CPU; C by stride
        as in the module docstring (112 at 16, 40 at 8, 1280 at 32)."""
        if stride not in (8, 16, 32):
            raise ValueError(f"dense_features stride must be 8, 16 or 32, got {stride}")
        maps = []
        with self._autocast():
            for x in self._input_batches(images):
                if stride == 32:
                    maps.append(self.net.extract_features(x).float().cpu())
                    continue
                last, _ = DENSE_BLOCKS[stride]
                x = self._stem(x)
                for block in self.net._blocks[: last + 1]:
                    x = block(x)  # drop-connect is inactive in eval mode
                maps.append(x.float().cpu())
        if not maps:
            size = self.input_size // stride
            channels = 1280 if stride == 32 else DENSE_BLOCKS[stride][1]
            return torch.zeros(0, channels, size, size)
        return torch.cat(maps)


@functools.lru_cache(maxsize=None)
def _cached(device: str, numerics: Numerics) -> EfficientNetLite0:
    return EfficientNetLite0.from_weights().to(device).with_numerics(numerics)


def load_effnet(device=None, numerics: Numerics = Numerics()) -> EfficientNetLite0:
    """The embedded EfficientNet-Lite0, loaded once per process, device and numerics."""
    return _cached(str(default_device(device)), numerics)
