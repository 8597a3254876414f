"""The base of every "what" encoder, and the image handling they share.

All encoders take uint8 RGB images (N, H, W, 3) in 0..255, as a numpy array or a tensor (or a
list of (H, W, 3) images of mixed sizes), apply their published input convention, and return
float32 embeddings (N, output_dim) on the CPU.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..errors import UsageError
from ..registry import ENCODERS
from . import weights as W

# Numeric precision of a frozen encoder's forward pass. "fp32": exact, the reference. "bf16":
# bfloat16 autocast, accepted only where it is measured to stay close to fp32: each time such an
# encoder is built, it embeds the masked slots of BF16_PROBE both ways, and every embedding must
# keep a cosine similarity of at least BF16_MIN_COSINE to its fp32 one. On the CPUs measured so
# far it does not (AVX512-BF16 and AVX2 alike, reports/speed.md), so there it is refused.
PRECISIONS = ("fp32", "bf16")
BF16_MIN_COSINE = 0.999
# Real slots as the slot encoder sees them (a 128² frame times one object's mask), written by
# benchmarks/bf16.py from the tasks' first episodes.
BF16_PROBE = Path(__file__).with_name("bf16_probe.npz")


@dataclass(frozen=True)
class Numerics:
    """How a frozen encoder does its sums. Each setting other than the reference (fp32, NCHW
    tensors, 64 images a pass, what every cache before these settings was made with) is faster
    somewhere and gives slightly different numbers, so the slot cache's key names it."""

    precision: str = "fp32"  # one of PRECISIONS
    channels_last: bool = False  # NHWC tensors: other convolution kernels
    batch_size: int = 64  # images per forward pass: on a CPU, small batches stay in its caches
    fold_batchnorm: bool = False  # BatchNorm folded into the convolution before it: one op less

    def tag(self) -> str:
        """The empty string for the reference, else what differs from it ("channels-last-batch8")."""
        parts = [self.precision] if self.precision != "fp32" else []
        parts += ["channels-last"] if self.channels_last else []
        parts += [f"batch{self.batch_size}"] if self.batch_size != 64 else []
        parts += ["folded-bn"] if self.fold_batchnorm else []
        return "-".join(parts)


def native_bf16(device) -> bool:
    """Whether ``device`` computes in bfloat16 natively (a CUDA GPU that supports it; a CPU with
    AVX512-BF16 or AMX). Named in a refusal; what decides is the measurement."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(getattr(torch.cpu, probe, lambda: False)() for probe in probes)


def check_precision(precision: str) -> None:
    if precision not in PRECISIONS:
        raise UsageError(f"unknown precision {precision!r}: choose one of {', '.join(PRECISIONS)}")


def bf16_probe() -> np.ndarray:
    """The masked slots bf16 is measured on: (N, 128, 128, 3) uint8."""
    with np.load(BF16_PROBE) as probe:
        return probe["slots"]


def check_bf16_agreement(cosine: float, device) -> None:
    """One line naming the fix when bf16 embeddings keep only ``cosine`` (the smallest over the
    probe) to their fp32 ones."""
    if cosine >= BF16_MIN_COSINE:
        return
    device = torch.device(device)
    kind = "native" if native_bf16(device) else "emulated"
    raise UsageError(
        f"what.precision = bf16: on this {device.type} ({kind} bfloat16) its embeddings of masked "
        f"slots keep a cosine similarity of only {cosine:.4f} to fp32, below {BF16_MIN_COSINE}; "
        "use --set what.precision=fp32"
    )


IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def default_device(device=None) -> torch.device:
    if device is not None:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def as_uint8_batches(images) -> list[torch.Tensor]:
    """Group the input into uint8 (n, H, W, 3) CPU tensors of one size each, in input order."""
    if isinstance(images, (list, tuple)):
        items = [_as_tensor(im) for im in images]
        for im in items:
            if im.ndim != 3:
                raise ValueError(f"expected (H, W, 3) images in the list, got shape {tuple(im.shape)}")
        groups: list[torch.Tensor] = []
        run: list[torch.Tensor] = []
        for im in items:
            if run and im.shape != run[0].shape:
                groups.append(torch.stack(run))
                run = []
            run.append(im)
        if run:
            groups.append(torch.stack(run))
        for g in groups:
            _check_nhwc(g)
        return groups
    batch = _as_tensor(images)
    _check_nhwc(batch)
    return [batch]


def _as_tensor(images) -> torch.Tensor:
    if isinstance(images, np.ndarray):
        images = torch.from_numpy(np.ascontiguousarray(images))
    if not isinstance(images, torch.Tensor):
        raise TypeError(f"expected a uint8 numpy array or tensor, got {type(images).__name__}")
    if images.dtype != torch.uint8:  # other dtypes are taken to hold 0..255 values too
        images = images.float().clamp(0, 255).round().to(torch.uint8)
    return images.detach().cpu()


def _check_nhwc(batch: torch.Tensor) -> None:
    if batch.ndim != 4 or batch.shape[-1] != 3:
        raise ValueError(f"expected uint8 images of shape (N, H, W, 3), got {tuple(batch.shape)}")


def resize_shorter_side(x: torch.Tensor, size: int) -> torch.Tensor:
    """Resize float NCHW so its shorter side is `size`, keeping the aspect ratio (torchvision's Resize(int))."""
    h, w = x.shape[-2:]
    if min(h, w) == size:
        return x
    if h <= w:
        new_h, new_w = size, int(size * w / h)
    else:
        new_h, new_w = int(size * h / w), size
    return resize(x, (new_h, new_w))


def resize(x: torch.Tensor, size) -> torch.Tensor:
    size = (size, size) if isinstance(size, int) else tuple(size)
    if tuple(x.shape[-2:]) == size:
        return x
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)


def center_crop(x: torch.Tensor, size: int) -> torch.Tensor:
    """torchvision's CenterCrop for inputs at least `size` on each side."""
    h, w = x.shape[-2:]
    top = int(round((h - size) / 2.0))
    left = int(round((w - size) / 2.0))
    return x[..., top : top + size, left : left + size]


def normalize(x: torch.Tensor, mean, std) -> torch.Tensor:
    mean = torch.tensor(mean, dtype=x.dtype, device=x.device).view(1, -1, 1, 1)
    std = torch.tensor(std, dtype=x.dtype, device=x.device).view(1, -1, 1, 1)
    return (x - mean) / std


def register_encoder(cls):
    """Class decorator: a frozen "what" encoder, registered under its ``name`` with its
    ``output_dim`` and the ``weights`` entry it loads."""
    return ENCODERS.register(cls.name, output_dim=cls.output_dim, weights=cls.weights)(cls)


class Encoder(nn.Module):
    """Base of every "what" encoder: `encode` batches uint8 images through `preprocess` + `embed`.

    Subclasses set `name` and `output_dim` and implement `preprocess` (float NCHW in 0..255 on the
    model's device → the network's input) and `embed` (network input → (n, output_dim)). Frozen
    encoders stay in eval mode even when a parent module calls `.train()`, so BatchNorm keeps its
    pre-trained statistics.
    """

    name = "encoder"
    output_dim = 0
    weights: str | None = None  # the weights-manager entry of its checkpoint (None: it loads none)
    frozen = True
    batch_size = 64  # images per forward pass inside `encode` (set from `numerics`)
    numerics = Numerics()  # how its sums are done, fixed when the encoder is built
    folds_batchnorm = False  # implements fold_batchnorm(); the others keep their BatchNorm layers

    def train(self, mode: bool = True):
        return super().train(False if self.frozen else mode)

    @property
    def device(self) -> torch.device:
        for tensor in self.parameters():
            return tensor.device
        for tensor in self.buffers():
            return tensor.device
        return torch.device("cpu")

    @classmethod
    def from_weights(cls, weights_dir=None) -> "Encoder":
        """The encoder with its official checkpoint, through the weights manager's checks."""
        return cls(W.load_checkpoint(cls.weights, weights_dir), W.checkpoint_path(cls.weights, weights_dir))

    @classmethod
    def build(cls, weights_dir=None, device=None, numerics: Numerics = Numerics()) -> "Encoder":
        return cls.from_weights(weights_dir).to(device).with_numerics(numerics)

    @classmethod
    def effective(cls, numerics: Numerics) -> Numerics:
        """What ``numerics`` changes for this encoder: folding applies to encoders that fold their
        BatchNorm (the others keep theirs), and an encoder with no output has nothing to compute.
        A sweep-wide setting thus never fails on one method, and caches are keyed by this."""
        if not cls.output_dim:
            return Numerics()
        if numerics.fold_batchnorm and not cls.folds_batchnorm:
            return dataclasses.replace(numerics, fold_batchnorm=False)
        return numerics

    def with_numerics(self, numerics: Numerics) -> "Encoder":
        """This encoder, set to do its forward passes as ``numerics`` says (see :meth:`effective`);
        bf16 only where it measures close to fp32 (:data:`BF16_MIN_COSINE`)."""
        check_precision(numerics.precision)
        if numerics.batch_size < 1:
            raise UsageError(f"encoder batch size {numerics.batch_size}: must be at least 1")
        numerics = self.effective(numerics)
        self.numerics, self.batch_size = numerics, numerics.batch_size
        if numerics.fold_batchnorm:
            self.fold_batchnorm()
        if numerics.channels_last:
            self.to(memory_format=torch.channels_last)
        if numerics.precision == "bf16":
            check_bf16_agreement(self.bf16_agreement(bf16_probe()), self.device)
        return self

    def bf16_agreement(self, images) -> float:
        """The smallest cosine similarity between this encoder's bf16 and fp32 embeddings of
        ``images``, its other settings as they are."""
        reduced = self.encode(images, bf16=True)
        exact = self.encode(images, bf16=False)
        return F.cosine_similarity(reduced, exact).min().item()

    def _autocast(self, bf16: bool | None = None):
        """bfloat16 autocast where ``bf16`` says so (default: where the encoder's numerics do)."""
        bf16 = self.numerics.precision == "bf16" if bf16 is None else bf16
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16)

    def preprocess(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def embed(self, x: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _input_batches(self, images):
        device = self.device
        for group in as_uint8_batches(images):
            for start in range(0, group.shape[0], self.batch_size):
                chunk = group[start : start + self.batch_size].to(device)
                x = self.preprocess(chunk.permute(0, 3, 1, 2).float())
                yield x.contiguous(memory_format=torch.channels_last) if self.numerics.channels_last else x

    @torch.no_grad()
    def encode(self, images, bf16: bool | None = None) -> torch.Tensor:
        """(N, H, W, 3) uint8 images in 0..255 → float32 (N, output_dim) on the CPU (in bfloat16
        autocast where ``bf16`` says so; default: where the encoder's numerics do)."""
        with self._autocast(bf16):
            out = [self._checked(x, self.embed(x)).float().cpu() for x in self._input_batches(images)]
        if not out:
            return torch.zeros(0, self.output_dim)
        return torch.cat(out)

    def _checked(self, batch: torch.Tensor, embedding: torch.Tensor) -> torch.Tensor:
        """``embed``'s output, refused unless it is one ``output_dim`` row per image: a plugin's
        encoder that returned fewer columns than it declares would otherwise be cut or padded
        somewhere downstream, or fail there with a message that names neither."""
        expected = (batch.shape[0], self.output_dim)
        if not isinstance(embedding, torch.Tensor) or tuple(embedding.shape) != expected:
            shape = (
                tuple(embedding.shape) if isinstance(embedding, torch.Tensor) else type(embedding).__name__
            )
            raise ValueError(
                f"encoder {self.name!r} embedded {batch.shape[0]} images as {shape}, but declares "
                f"output_dim {self.output_dim}: its embed() must return (images, {self.output_dim})"
            )
        return embedding


@register_encoder
class NoEncoder(Encoder):
    """The "none" encoder: no visual features at all (output_dim 0)."""

    name = "none"
    output_dim = 0

    @classmethod
    def build(cls, weights_dir=None, device=None, numerics: Numerics = Numerics()) -> "NoEncoder":
        return cls().with_numerics(numerics)

    @torch.no_grad()
    def encode(self, images) -> torch.Tensor:
        n = sum(g.shape[0] for g in as_uint8_batches(images))
        return torch.zeros(n, 0)
