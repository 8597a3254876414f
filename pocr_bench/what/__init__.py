"""The "what" half: frozen pre-trained image encoders that embed masked object slots or frames.

``build_encoder(name)`` returns a ``torch.nn.Module`` with ``name``, ``output_dim`` and
``encode(images) -> (N, output_dim)`` for uint8 (N, H, W, 3) images. Torch and the model
libraries are imported only when an encoder is built, so importing this package is cheap.
"""

from __future__ import annotations

from ..errors import UsageError

ENCODERS = ("effnet", "liv", "r3m", "imagenet", "none")
OUTPUT_DIMS = {"effnet": 1280, "liv": 1024, "r3m": 2048, "imagenet": 2048, "none": 0}
WEIGHTS = {"effnet": "effnet", "liv": "liv", "r3m": "r3m", "imagenet": "imagenet"}  # encoder → weights entry


def build_encoder(name: str, weights_dir=None, device=None):
    """The named frozen encoder on `device` (default: cuda when available, else cpu).

    Weights come from the weights folder (see ``pocr_bench.what.weights``); a missing, corrupt or
    mismatched file raises ``WeightsError``. "effnet" is embedded and shared per process.
    """
    if name not in ENCODERS:
        raise UsageError(f"unknown encoder {name!r}; choose one of: {', '.join(ENCODERS)}")
    from .resnet import default_device

    device = default_device(device)
    if name == "effnet":
        from .efficientnet import load_effnet

        return load_effnet(device)
    if name == "none":
        from .resnet import NoEncoder

        return NoEncoder()
    if name == "imagenet":
        from .resnet import ImageNetResNet50 as cls
    elif name == "r3m":
        from .resnet import R3MResNet50 as cls
    else:
        from .liv import LIVResNet50 as cls
    return cls.from_weights(weights_dir).to(device)


__all__ = ["ENCODERS", "OUTPUT_DIMS", "WEIGHTS", "build_encoder"]
