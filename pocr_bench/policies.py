"""Behaviour-cloning policies: one method's observation input -> the next keyframe.

A policy takes a dict of batch-first tensors, built by :func:`pocr_bench.inputs.policy_inputs`:

- ``proprio``  (B, 9)            end-effector position, quaternion, finger opening, keyframes
                                   reached so far (every policy)
- ``slots``    (B, k, D)         slot vectors: frozen embedding, location, valid flag
- ``features`` (B, D)            a frozen whole-image feature (flat baselines)
- ``rgb``      (B, H, W, 3)      uint8 frames (Scratch, trained end to end)
- ``masks``    (B, k, H, W)      bool slot masks (slot Scratch: each slot's masked frame)
- ``crops``    (B, k, c, c, 3)   uint8 object crops (VIMA object tokens)

Recurrent policies take the same entries with a time axis after the batch axis (B, T, ...).
Policies are built from example inputs (the training frames), which fix their shapes. Float
entries are standardised per feature with statistics of the training set (shared by all slots,
so set policies stay permutation invariant), stored as buffers so a saved policy carries them;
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
- ``vima``: object tokens (a from-scratch crop CNN plus an embedded bounding box), a transformer
  encoder over the valid tokens and a proprioception token, mean-pooled, then the MLP.
- ``rnn``: BC-RNN as in robomimic: a per-step encoding of whatever frozen inputs the method has,
  a 2-layer LSTM (400) over the keyframe history, then a linear head.

All predict 10 numbers: position normalised to the workspace (3), rotation as the first two
columns of its matrix (6), and the gripper's open flag (1).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

ACTION_DIM = 10
PROPRIO_DIM = 9
STANDARDISED = ("proprio", "slots", "features")
MIN_STD = 0.01
POLICIES = ("slot_mlp", "slot_attention", "flat_mlp", "scratch_flat", "scratch_slots", "vima", "rnn")


def mlp(inputs: int, hidden=(256, 256), outputs: int = ACTION_DIM) -> nn.Sequential:
    layers, width = [], inputs
    for size in hidden:
        layers += [nn.Linear(width, size), nn.LeakyReLU()]
        width = size
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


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

    def __init__(self, examples: dict[str, np.ndarray]):
        super().__init__()
        self.standardize = Standardize(examples)

    def forward(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        return self.predict(self.standardize(inputs))

    def predict(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        raise NotImplementedError

    def reset(self) -> None:
        """Start of an episode (recurrent policies forget their history)."""

    def act(self, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """One rollout step: a batch of one observation -> (1, ACTION_DIM)."""
        return self(inputs)


class SlotMLP(Policy):
    def __init__(self, examples):
        super().__init__(examples)
        k, d = examples["slots"].shape[1:]
        self.head = mlp(k * d + PROPRIO_DIM)

    def predict(self, x):
        return self.head(torch.cat([x["slots"].flatten(1), x["proprio"]], dim=1))


class SlotAttention(Policy):
    def __init__(self, examples, hidden: int = 256, heads: int = 4):
        super().__init__(examples)
        self.project = nn.Linear(examples["slots"].shape[-1], hidden)
        self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.head = mlp(hidden + PROPRIO_DIM)

    def predict(self, x):
        tokens = self.project(x["slots"])
        mixed, _ = self.attention(tokens, tokens, tokens, need_weights=False)
        return self.head(torch.cat([mixed.sum(1), x["proprio"]], dim=1))


class FlatMLP(Policy):
    def __init__(self, examples):
        super().__init__(examples)
        self.head = mlp(examples["features"].shape[-1] + PROPRIO_DIM)

    def predict(self, x):
        return self.head(torch.cat([x["features"], x["proprio"]], dim=1))


def images_to_float(images: torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float (N, 3, H, W) in 0..1, leading axes flattened."""
    return images.reshape(-1, *images.shape[-3:]).permute(0, 3, 1, 2).float() / 255.0


class ScratchFlat(Policy):
    def __init__(self, examples, image_size: int = 128, width: int = 32, embedding: int = 256):
        from .what.scratch import ScratchCNN

        super().__init__(examples)
        self.encoder = ScratchCNN(embedding, image_size, width)
        self.head = mlp(embedding + PROPRIO_DIM)

    def predict(self, x):
        return self.head(torch.cat([self.encoder(images_to_float(x["rgb"])), x["proprio"]], dim=1))


class ScratchSlots(Policy):
    """Each valid slot's masked frame through a CNN trained with the policy; empty slots are zero."""

    def __init__(self, examples, image_size: int = 128, width: int = 32, embedding: int = 256):
        from .what.scratch import ScratchCNN

        super().__init__(examples)
        k, d = examples["slots"].shape[1:]
        self.encoder = ScratchCNN(embedding, image_size, width)
        self.head = mlp(k * (embedding + d) + PROPRIO_DIM)

    def predict(self, x):
        valid = x["masks"].flatten(2).bool().any(-1)                                # (B, k)
        batch, slot = torch.nonzero(valid, as_tuple=True)
        masked = x["rgb"][batch] * x["masks"][batch, slot][..., None].to(torch.uint8)
        embeddings = x["slots"].new_zeros(*valid.shape, self.encoder.output_dim)
        if len(batch):
            embeddings[batch, slot] = self.encoder(images_to_float(masked))
        slots = torch.cat([embeddings, x["slots"]], dim=-1)
        return self.head(torch.cat([slots.flatten(1), x["proprio"]], dim=1))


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


class VimaTokens(Policy):
    """Object tokens from crops and boxes, a transformer encoder over them, mean-pooled over valid tokens."""

    def __init__(self, examples, cnn_width: int = 32, width: int = 128, heads: int = 4, layers: int = 2):
        super().__init__(examples)
        self.crop = CropCNN(width, cnn_width)
        self.box = nn.Sequential(nn.Linear(examples["slots"].shape[-1], width), nn.ReLU(), nn.Linear(width, width))
        self.proprio = nn.Linear(PROPRIO_DIM, width)
        layer = nn.TransformerEncoderLayer(width, heads, dim_feedforward=2 * width, dropout=0.0, batch_first=True)
        self.transformer = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.head = mlp(width)

    def predict(self, x):
        crops, slots = x["crops"], x["slots"]
        valid = (crops.flatten(2) != 0).any(-1)                                     # (B, k)
        batch, slot = torch.nonzero(valid, as_tuple=True)
        tokens = self.box(slots)
        crop_tokens = tokens.new_zeros(tokens.shape)
        if len(batch):
            crop_tokens[batch, slot] = self.crop(images_to_float(crops[batch, slot]))
        tokens = torch.cat([self.proprio(x["proprio"])[:, None], tokens + crop_tokens], dim=1)
        keep = torch.cat([valid.new_ones(len(valid), 1), valid], dim=1)
        mixed = self.transformer(tokens, src_key_padding_mask=~keep)
        pooled = (mixed * keep[..., None]).sum(1) / keep.sum(1, keepdim=True)
        return self.head(pooled)


class RecurrentPolicy(Policy):
    """BC-RNN: inputs (B, T, ...) -> (B, T, ACTION_DIM); ``act`` carries the LSTM state across steps."""

    recurrent = True

    def __init__(self, examples, hidden: int = 400, layers: int = 2, embedding: int = 256):
        super().__init__(examples)
        self.keys = [k for k in ("slots", "features") if k in examples]
        width = sum(int(np.prod(examples[k].shape[1:])) for k in self.keys) + PROPRIO_DIM
        self.encode = nn.Sequential(nn.Linear(width, embedding), nn.LeakyReLU())
        self.lstm = nn.LSTM(embedding, hidden, layers, batch_first=True)
        self.head = nn.Linear(hidden, ACTION_DIM)
        self.state = None

    def predict(self, x, state=None):
        steps = torch.cat([x[k].flatten(2) for k in self.keys] + [x["proprio"]], dim=2)
        out, state = self.lstm(self.encode(steps), state)
        return self.head(out), state

    def forward(self, inputs):
        return self.predict(self.standardize(inputs))[0]

    def reset(self) -> None:
        self.state = None

    def act(self, inputs):
        step = {k: v[:, None] for k, v in inputs.items()}
        out, self.state = self.predict(self.standardize(step), self.state)
        return out[:, -1]


def build_policy(kind: str, examples: dict[str, np.ndarray], image_size: int = 128, cnn_width: int = 32) -> Policy:
    """A policy for inputs shaped like ``examples`` (the training inputs: their shapes and statistics);
    ``image_size`` and ``cnn_width`` size the CNNs that Scratch trains from pixels."""
    if kind == "slot_mlp":
        return SlotMLP(examples)
    if kind == "slot_attention":
        return SlotAttention(examples)
    if kind == "flat_mlp":
        return FlatMLP(examples)
    if kind == "scratch_flat":
        return ScratchFlat(examples, image_size, cnn_width)
    if kind == "scratch_slots":
        return ScratchSlots(examples, image_size, cnn_width)
    if kind == "vima":
        return VimaTokens(examples, cnn_width)
    if kind == "rnn":
        return RecurrentPolicy(examples)
    raise ValueError(f"unknown policy {kind!r}: choose one of {', '.join(POLICIES)}")
