"""Behaviour-cloning policies: one method's observation input -> the next keyframe.

A policy takes a dict of batch-first tensors, built by :func:`pocr_bench.learn.inputs.policy_inputs`:

- ``proprio``  (B, P)            finger opening (and, with ``policy.proprio = "pose+gripper"``,
                                   the end-effector pose), keyframes reached so far (every policy)
- ``slots``    (B, k, D)         slot vectors: frozen embedding, location, valid flag
- ``features`` (B, D)            a frozen whole-image feature (flat baselines), or the
                                   privileged object poses (``state``)
- ``rgb``      (B, H, W, 3)      uint8 frames (Scratch, trained end to end)
- ``masks``    (B, k, H, W)      bool slot masks (slot Scratch: each slot's masked frame)
- ``crops``    (B, k, c, c, 3)   uint8 object crops (VIMA object tokens)

Recurrent policies take the same entries with a time axis after the batch axis (B, T, ...).
Policies are built from example inputs (the training frames), which fix their shapes. Frozen
embeddings (the first ``frozen_dim`` columns of ``slots`` or ``features``) are first projected
onto their leading principal components, fitted on the examples (shared by all slots); see
:class:`Reduce`. Float entries are then standardised per feature with statistics of the
training set (shared by all slots, so set policies stay permutation invariant), stored as
buffers so a saved policy carries them;
constant features (a slot that is always valid) are only centred, and no feature is scaled up
by more than 1 / MIN_STD.

Architectures:

- ``slot_mlp``: the k slots concatenated with proprioception -> MLP [256, 256], LeakyReLU (the
  paper's simulation setting).
- ``slot_attention``: each slot projected to 256, self-attention (4 heads), summed over slots, so
  the output ignores slot order, then the MLP (the paper's equation 1).
- ``flat_mlp``: a whole-image feature through the same MLP.
- ``scratch_flat`` / ``scratch_slots``: a CNN trained from scratch with the policy, on the whole
  frame or on every valid slot's masked frame (then as ``slot_mlp``).
- ``crop_slots``: as ``scratch_slots`` with VIMA's crop CNN on each slot's object crop.
- ``vima``: object tokens (a from-scratch crop CNN plus an embedded bounding box), a transformer
  encoder over the valid tokens and a proprioception token, mean-pooled, then the MLP.
- ``vima_frozen``: ``vima`` with each token made from the slot's frozen embedding and box.
- ``rnn``: BC-RNN as in robomimic: a per-step encoding of whatever frozen inputs the method has,
  a 2-layer LSTM (400) over the keyframe history, then a linear head.

All predict 10 numbers: position normalised to the workspace (3), rotation as the first two
columns of its matrix (6), and the gripper's open flag (1).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ..config import PolicyConfig
from ..errors import UsageError
from ..registry import POLICIES
from ..what.encoder import resize
from ..what.scratch import ScratchCNN

ACTION_DIM = 10
STANDARDISED = ("proprio", "slots", "features")
MIN_STD = 0.01
PIXEL_CHUNK = 512  # slot images masked at full size at a time
# The settings only a CNN trained from scratch reads: each policy names those it reads (``reads``,
# () for none), so a comparison across one of them knows which methods it leaves as they are; a
# policy that names nothing (a plugin's) is taken to read them all.
CNN_SETTINGS = ("policy.scratch_image_size", "policy.scratch_width")


def mlp(inputs: int, hidden=(256, 256), outputs: int = ACTION_DIM) -> nn.Sequential:
    layers, width = [], inputs
    for size in hidden:
        layers += [nn.Linear(width, size), nn.LeakyReLU()]
        width = size
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


class Reduce(nn.Module):
    """Frozen embeddings onto their ``dims`` leading principal components, fitted on the examples.

    Why: a 1280-d EfficientNet embedding per slot let the policy tell the training frames apart
    by their appearance and ignore the slots' boxes, so rollouts failed where the same slots
    without an embedding succeeded (see the README's "Learning stack"). The projection is fixed,
    part of the policy, and applied to slot and flat features alike.
    """

    def __init__(self, examples: dict[str, np.ndarray], frozen_dim: int, dims: int):
        super().__init__()
        self.frozen_dim = frozen_dim if 0 < dims < frozen_dim else 0
        self.key = next((k for k in ("slots", "features") if k in examples), None)
        if not self.frozen_dim or self.key is None:
            self.frozen_dim = 0
            return
        values = np.asarray(examples[self.key], dtype=np.float64)
        if self.key == "slots":
            values = values[values[..., -1] > 0.5]  # valid slots only: empty ones are all zero
        values = torch.from_numpy(values.reshape(-1, values.shape[-1])[:, :frozen_dim])
        if len(values) < 2:
            raise UsageError(
                f"the embedding reduction (what.pca_dims = {dims}) is fitted on the training frames' "
                f"valid slots, and they hold {len(values)}: raise data.image_size (objects' masks "
                "vanish in small images) or set what.pca_dims=0"
            )
        mean = values.mean(0)
        # Eigenvectors of the covariance, largest first, each signed so its largest entry is
        # positive (eigh's signs are arbitrary): the same examples give the same projection.
        _, vectors = torch.linalg.eigh(torch.cov((values - mean).T))
        basis = vectors.flip(1)[:, :dims]
        basis = basis * torch.sign(basis.gather(0, basis.abs().argmax(0, keepdim=True)))
        self.register_buffer("mean", mean.float())
        self.register_buffer("basis", basis.float())

    def forward(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        if not self.frozen_dim:
            return inputs
        values = inputs[self.key].float()
        reduced = (values[..., : self.frozen_dim] - self.mean) @ self.basis
        return inputs | {self.key: torch.cat([reduced, values[..., self.frozen_dim :]], dim=-1)}

    def numpy(self, examples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The reduction of numpy examples (to fit the standardisation on what it will see)."""
        if not self.frozen_dim:
            return examples
        with torch.no_grad():
            out = self({self.key: torch.from_numpy(np.asarray(examples[self.key], dtype=np.float32))})
        return examples | {self.key: out[self.key].numpy()}


class Standardize(nn.Module):
    """(x - mean) / std per feature (the last axis) of the float inputs, from training-set statistics."""

    def __init__(self, examples: dict[str, np.ndarray]):
        super().__init__()
        self.keys = [k for k in STANDARDISED if k in examples]
        for key in self.keys:
            values = np.asarray(examples[key], dtype=np.float64)
            values = values.reshape(-1, values.shape[-1])  # one statistic per feature, shared by all slots
            std = values.std(0)
            std[std < 1e-6] = 1.0  # constant: only centred
            # Barely varying features are not blown up: a change the demos never showed would
            # otherwise dominate the input at rollout time.
            std = np.maximum(std, MIN_STD)
            self.register_buffer(f"mean_{key}", torch.from_numpy(values.mean(0)).float())
            self.register_buffer(f"std_{key}", torch.from_numpy(std).float())

    def forward(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = dict(inputs)
        for key in self.keys:
            out[key] = (inputs[key].float() - getattr(self, f"mean_{key}")) / getattr(self, f"std_{key}")
        return out


class Policy(nn.Module):
    """Base: standardise, then ``predict``. Feed-forward policies keep no state between steps."""

    recurrent = False

    def __init__(
        self, examples: dict[str, np.ndarray], config: PolicyConfig, frozen_dim: int = 0, pca_dims: int = 0
    ):
        super().__init__()
        self.reduce = Reduce(examples, frozen_dim, pca_dims)
        examples = self.reduce.numpy(examples)
        self.standardize = Standardize(examples)
        self.proprio_dim = examples["proprio"].shape[-1]
        self.slot_dim = examples["slots"].shape[-1] if "slots" in examples else 0
        self.feature_dim = examples["features"].shape[-1] if "features" in examples else 0

    def pixels(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Each example's images as the CNN takes them (float, resized): a function of the example
        alone, so the BC loop applies it to the training set once rather than to every batch."""
        return inputs

    def prepare(self, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.standardize(self.reduce(inputs))

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.predict_pixels(self.pixels(inputs))

    def predict_pixels(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The prediction for inputs that went through :meth:`pixels` already."""
        return self.predict(self.prepare(inputs))

    def predict(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        raise NotImplementedError

    def act(self, inputs: dict[str, torch.Tensor], state=None) -> tuple[torch.Tensor, object]:
        """One rollout step: a batch of observations and the episodes' memory of their earlier
        steps (None at their start) -> (B, ACTION_DIM) and the memory to pass with the next step.
        The policy itself keeps nothing, so episodes stepped side by side can share it."""
        return self(inputs), None


@POLICIES.register("slot_mlp", inputs=("slots", "proprio"), reads=())
class SlotMLP(Policy):
    def __init__(self, examples, config, frozen_dim=0, pca_dims=0):
        super().__init__(examples, config, frozen_dim, pca_dims)
        self.head = mlp(examples["slots"].shape[1] * self.slot_dim + self.proprio_dim, config.hidden)

    def predict(self, x):
        return self.head(torch.cat([x["slots"].flatten(1), x["proprio"]], dim=1))


@POLICIES.register("slot_attention", inputs=("slots", "proprio"), reads=())
class SlotAttention(Policy):
    def __init__(self, examples, config, frozen_dim=0, pca_dims=0):
        super().__init__(examples, config, frozen_dim, pca_dims)
        self.project = nn.Linear(self.slot_dim, config.attention_width)
        self.attention = nn.MultiheadAttention(
            config.attention_width, config.attention_heads, batch_first=True
        )
        self.head = mlp(config.attention_width + self.proprio_dim, config.hidden)

    def predict(self, x):
        tokens = self.project(x["slots"])
        mixed, _ = self.attention(tokens, tokens, tokens, need_weights=False)
        return self.head(torch.cat([mixed.sum(1), x["proprio"]], dim=1))


@POLICIES.register("flat_mlp", inputs=("features", "proprio"), reads=())
class FlatMLP(Policy):
    def __init__(self, examples, config, frozen_dim=0, pca_dims=0):
        super().__init__(examples, config, frozen_dim, pca_dims)
        self.head = mlp(self.feature_dim + self.proprio_dim, config.hidden)

    def predict(self, x):
        return self.head(torch.cat([x["features"], x["proprio"]], dim=1))


def images_to_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float (N, 3, H, W) in 0..1, leading axes flattened."""
    return images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0


@POLICIES.register("scratch_flat", inputs=("rgb", "proprio"), pixels=True, revision=2, reads=CNN_SETTINGS)
class ScratchFlat(Policy):
    def __init__(self, examples, config, frozen_dim=0, pca_dims=0, embedding: int = 256):
        super().__init__(examples, config)
        self.encoder = ScratchCNN(embedding, config.scratch_image_size, config.scratch_width)
        self.head = mlp(embedding + self.proprio_dim, config.hidden)

    def pixels(self, inputs):
        return inputs | {"rgb": resize(images_to_float(inputs["rgb"]), self.encoder.image_size)}

    def predict(self, x):
        return self.head(torch.cat([self.encoder(x["rgb"]), x["proprio"]], dim=1))


class TrainedWhatSlots(Policy):
    """Each valid slot's image through a CNN trained with the policy, beside its slot vector (the
    location and valid flag), then as ``slot_mlp``; empty slots' embeddings are zero. Subclasses
    say which image a slot has."""

    def __init__(self, examples, config, encoder: nn.Module, embedding: int):
        super().__init__(examples, config)
        self.encoder = encoder
        self.head = mlp(
            examples["slots"].shape[1] * (embedding + self.slot_dim) + self.proprio_dim, config.hidden
        )
        self.embedding = embedding

    def slot_images(self, x) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, k) valid slots, and the valid slots' images as float (N, 3, h, w), in that order."""
        raise NotImplementedError

    def predict(self, x):
        valid, images = self.slot_images(x)
        embeddings = x["slots"].new_zeros(*valid.shape, self.embedding)
        if len(images):
            embeddings[valid] = self.encoder(images)
        slots = torch.cat([embeddings, x["slots"]], dim=-1)
        return self.head(torch.cat([slots.flatten(1), x["proprio"]], dim=1))


@POLICIES.register(
    "scratch_slots",
    inputs=("rgb", "masks", "slots", "proprio"),
    pixels=True,
    revision=2,
    reads=CNN_SETTINGS,
)
class ScratchSlots(TrainedWhatSlots):
    """The Scratch "what" (GROOT-like): each slot's masked frame through a :class:`ScratchCNN`."""

    def __init__(self, examples, config, frozen_dim=0, pca_dims=0, embedding: int = 256):
        encoder = ScratchCNN(embedding, config.scratch_image_size, config.scratch_width)
        super().__init__(examples, config, encoder, embedding)

    def pixels(self, inputs):
        """Each valid slot's masked frame, float and resized to the CNN's input, in place of the
        frame and masks: (B, k, s, s, 3), zero for empty slots. Made once for the training set
        because masking and resizing in every batch took two thirds of a training step. Kept
        channels-last, the layout the resize gives, as a convolution's sums depend on the layout."""
        rgb, masks = inputs["rgb"], inputs["masks"]
        valid = masks.flatten(2).bool().any(-1)
        size = self.encoder.image_size
        images = torch.zeros(*valid.shape, size, size, 3, device=rgb.device)
        batch, slot = torch.nonzero(valid, as_tuple=True)
        for start in range(0, len(batch), PIXEL_CHUNK):  # the full-size float frames of a chunk only
            b, k = batch[start : start + PIXEL_CHUNK], slot[start : start + PIXEL_CHUNK]
            masked = rgb[b] * masks[b, k][..., None].to(torch.uint8)
            images[b, k] = resize(images_to_float(masked), size).permute(0, 2, 3, 1)
        rest = {key: value for key, value in inputs.items() if key not in ("rgb", "masks")}
        return rest | {"slot_images": images, "valid": valid}

    def slot_images(self, x):
        return x["valid"], x["slot_images"][x["valid"]].permute(0, 3, 1, 2)


def crops_to_float(inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """uint8 crops (B, k, h, w, 3) -> float (B, k, 3, h, w) in 0..1, and ``valid`` (B, k): the
    slots with an object (empty slots' crops are black)."""
    crops = inputs["crops"]
    return inputs | {
        "crops": images_to_float(crops).reshape(*crops.shape[:2], *crops.shape[-1:], *crops.shape[-3:-1]),
        "valid": (crops.flatten(2) != 0).any(-1),
    }


@POLICIES.register(
    "crop_slots", inputs=("crops", "slots", "proprio"), pixels=True, reads=("policy.scratch_width",)
)
class CropSlots(TrainedWhatSlots):
    """VIMA's "what" in the slot MLP: each slot's object crop through VIMA's :class:`CropCNN`."""

    def __init__(self, examples, config, frozen_dim=0, pca_dims=0, embedding: int = 128):
        super().__init__(examples, config, CropCNN(embedding, config.scratch_width), embedding)

    def pixels(self, inputs):
        return crops_to_float(inputs)

    def slot_images(self, x):
        return x["valid"], x["crops"][x["valid"]]


class CropCNN(nn.Module):
    """VIMA's object-crop encoder, trained from scratch: three stride-2 convolutions and a linear layer."""

    def __init__(self, output_dim: int, width: int = 32):
        super().__init__()
        channels = (3, width, 2 * width, 4 * width)
        layers = []
        for cin, cout in zip(channels[:-1], channels[1:]):
            layers += [nn.Conv2d(cin, cout, 3, stride=2, padding=1), nn.ReLU(inplace=True)]
        self.features = nn.Sequential(*layers)
        self.head = nn.Linear(channels[-1], output_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(images).mean(dim=(2, 3)))


@POLICIES.register("vima", inputs=("crops", "slots", "proprio"), pixels=True, reads=("policy.scratch_width",))
class VimaTokens(Policy):
    """Object tokens from crops and boxes, a transformer encoder over them, mean-pooled over valid tokens."""

    def __init__(self, examples, config, frozen_dim=0, pca_dims=0, width: int = 128, layers: int = 2):
        super().__init__(examples, config, frozen_dim, pca_dims)
        heads = config.attention_heads
        self.crop = CropCNN(width, config.scratch_width) if "crops" in examples else None
        self.box = nn.Sequential(nn.Linear(self.slot_dim, width), nn.ReLU(), nn.Linear(width, width))
        self.proprio = nn.Linear(self.proprio_dim, width)
        layer = nn.TransformerEncoderLayer(
            width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.head = mlp(width, config.hidden)

    def pixels(self, inputs):
        return crops_to_float(inputs)

    def object_tokens(self, x) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, k, width) tokens of the slots and (B, k) which slots hold an object."""
        crops, tokens, valid = x["crops"], self.box(x["slots"]), x["valid"]
        crop_tokens = tokens.new_zeros(tokens.shape)
        if valid.any():
            crop_tokens[valid] = self.crop(crops[valid])
        return tokens + crop_tokens, valid

    def predict(self, x):
        tokens, valid = self.object_tokens(x)
        tokens = torch.cat([self.proprio(x["proprio"])[:, None], tokens], dim=1)
        keep = torch.cat([valid.new_ones(len(valid), 1), valid], dim=1)
        mixed = self.transformer(tokens, src_key_padding_mask=~keep)
        pooled = (mixed * keep[..., None]).sum(1) / keep.sum(1, keepdim=True)
        return self.head(pooled)


@POLICIES.register("vima_frozen", inputs=("slots", "proprio"), reads=())
class VimaFrozenTokens(VimaTokens):
    """VIMA's tokens and transformer with a frozen "what": each token is the MLP of the slot's
    frozen embedding (reduced as every frozen embedding is), location and valid flag, in place
    of a crop CNN trained with the policy plus a box MLP."""

    def prepare(self, inputs):
        # the valid flag (the slot vector's last column) read before standardisation shifts it
        return super().prepare(inputs) | {"valid": inputs["slots"][..., -1] > 0.5}

    def pixels(self, inputs):
        return inputs

    def object_tokens(self, x):
        return self.box(x["slots"]), x["valid"]


@POLICIES.register("rnn", inputs=("slots|features", "proprio"), reads=())
class RecurrentPolicy(Policy):
    """BC-RNN: inputs (B, T, ...) -> (B, T, ACTION_DIM); ``act`` passes the LSTM state from step to step."""

    recurrent = True

    def __init__(
        self,
        examples,
        config,
        frozen_dim=0,
        pca_dims=0,
        hidden: int = 400,
        layers: int = 2,
        embedding: int = 256,
    ):
        super().__init__(examples, config, frozen_dim, pca_dims)
        self.keys = [k for k in ("slots", "features") if k in examples]
        width = (
            (examples["slots"].shape[-2] * self.slot_dim if "slots" in examples else 0)
            + self.feature_dim
            + self.proprio_dim
        )
        self.encode = nn.Sequential(nn.Linear(width, embedding), nn.LeakyReLU())
        self.lstm = nn.LSTM(embedding, hidden, layers, batch_first=True)
        self.head = nn.Linear(hidden, ACTION_DIM)

    def predict(self, x, state=None):
        steps = torch.cat([x[k].flatten(2) for k in self.keys] + [x["proprio"]], dim=2)
        out, state = self.lstm(self.encode(steps), state)
        return self.head(out), state

    def predict_pixels(self, inputs):
        return self.predict(self.prepare(inputs))[0]

    def act(self, inputs, state=None):
        step = {k: v[:, None] for k, v in inputs.items()}
        out, state = self.predict(self.prepare(step), state)
        return out[:, -1], state


def build_policy(
    kind: str,
    examples: dict[str, np.ndarray],
    config: PolicyConfig | None = None,
    frozen_dim: int = 0,
    pca_dims: int = 0,
) -> Policy:
    """A policy for inputs shaped like ``examples`` (the training inputs: their shapes and statistics).

    ``frozen_dim``: how many leading columns of ``slots`` / ``features`` are a frozen embedding,
    projected onto ``pca_dims`` principal components (0: kept whole).
    """
    return POLICIES.get(kind).target(examples, config or PolicyConfig(), frozen_dim, pca_dims)
