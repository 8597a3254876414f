"""Behaviour-cloning policies over slots or flat features (plus proprioception).

- SlotMLP: the k slots (embedding, location, valid flag) concatenated, with proprioception,
  through an MLP [256, 256] with LeakyReLU (the paper's simulation setting).
- SlotAttention: each slot projected to 256, self-attention over slots (4 heads), summed over
  slots (so the output ignores slot order), then the MLP (the paper's equation 1).
- FlatMLP: a whole-image feature with proprioception through the same MLP.

All predict a keyframe as 10 numbers: position normalised to the workspace (3), rotation as
the first two columns of its matrix (6), and the gripper's open flag (1).
"""

from __future__ import annotations

import torch
from torch import nn

ACTION_DIM = 10
PROPRIO_DIM = 8


def mlp(inputs: int, hidden=(256, 256), outputs: int = ACTION_DIM) -> nn.Sequential:
    layers, width = [], inputs
    for size in hidden:
        layers += [nn.Linear(width, size), nn.LeakyReLU()]
        width = size
    layers.append(nn.Linear(width, outputs))
    return nn.Sequential(*layers)


class SlotMLP(nn.Module):
    def __init__(self, num_slots: int, slot_dim: int):
        super().__init__()
        self.head = mlp(num_slots * slot_dim + PROPRIO_DIM)

    def forward(self, slots: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([slots.flatten(1), proprio], dim=1))


class SlotAttention(nn.Module):
    def __init__(self, num_slots: int, slot_dim: int, hidden: int = 256, heads: int = 4):
        super().__init__()
        self.project = nn.Linear(slot_dim, hidden)
        self.attention = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.head = mlp(hidden + PROPRIO_DIM)

    def forward(self, slots: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        tokens = self.project(slots)
        mixed, _ = self.attention(tokens, tokens, tokens, need_weights=False)
        return self.head(torch.cat([mixed.sum(1), proprio], dim=1))


class FlatMLP(nn.Module):
    def __init__(self, feature_dim: int):
        super().__init__()
        self.head = mlp(feature_dim + PROPRIO_DIM)

    def forward(self, features: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        return self.head(torch.cat([features, proprio], dim=1))


def build_policy(kind: str, input_shape: tuple[int, ...]) -> nn.Module:
    if kind == "slot_mlp":
        return SlotMLP(*input_shape)
    if kind == "slot_attention":
        return SlotAttention(*input_shape)
    if kind == "flat_mlp":
        return FlatMLP(*input_shape)
    raise ValueError(f"unknown policy {kind!r}")
