"""The "what" half: frozen pre-trained image encoders that embed masked object slots or frames.

Each encoder is a class in this package, registered with ``@register_encoder``
(:mod:`pocr_bench.what.encoder`) under its name, with its output width and checkpoint:
``pocr_bench.registry.ENCODERS`` lists them. ``build_encoder(name)`` returns a
``torch.nn.Module`` with ``name``, ``output_dim`` and ``encode(images) -> (N, output_dim)`` for
uint8 (N, H, W, 3) images. Torch and the model libraries are imported only when an encoder is
looked up, so importing this package is cheap.
"""

from __future__ import annotations

from ..registry import ENCODERS


def build_encoder(name: str, weights_dir=None, device=None, numerics=None):
    """The named frozen encoder on `device` (default: cuda when available, else cpu), doing its
    sums as ``numerics`` says (a ``pocr_bench.what.encoder.Numerics``; default: the reference).

    Weights come from the weights folder (see ``pocr_bench.what.weights``); a missing, corrupt or
    mismatched file raises ``WeightsError``. "effnet" is embedded and shared per process.
    """
    entry = ENCODERS.get(name)
    from .encoder import Numerics, default_device  # noqa: PLC0415 (start-up: importing the package stays torch-free)

    return entry.target.build(weights_dir, default_device(device), numerics or Numerics())


def effective_numerics(name: str, numerics):
    """What ``numerics`` (a ``pocr_bench.what.encoder.Numerics``) changes for the named encoder:
    what its caches are keyed by (see ``Encoder.effective``)."""
    return ENCODERS.get(name).target.effective(numerics)


__all__ = ["ENCODERS", "build_encoder", "effective_numerics"]
