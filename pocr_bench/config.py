"""The run configuration: one typed tree holding every setting that changes a result.

A preset is a sweep (which tasks, methods and seeds) plus a :class:`RunConfig`. The tree is
hashed whole into every result row's ``config_hash`` and saved in the row, so a change to any
setting re-runs the rows it affects and nothing else (the job lists are not part of it: adding a
method re-runs no finished row). ``--set train.learning_rate=1e-3`` overrides one leaf.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import types
import typing
from dataclasses import asdict, dataclass, field

from .errors import UsageError
from .seeds import SEED_STRIDE, check_collection_seed
from .where.pipeline import WhereConfig

# A setting added after results were recorded: at its default it is left out of the hash, so the
# rows recorded before it existed (which ran at that default) stay valid.
ADDED_LATER = {"hashed_only_when_set": True}


def hashed_dict(config) -> dict:
    """The tree as hashed: every leaf, less those added later that sit at their default."""
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            out[f.name] = hashed_dict(value)
        elif not (f.metadata.get("hashed_only_when_set") and value == f.default):
            out[f.name] = value
    return out


@dataclass(frozen=True)
class DataConfig:
    demos: int = 20  # demos a run trains on (the demo-count ablation adds others)
    image_size: int = 128  # camera image side
    collection_seed: int = 0  # `collect --seed`


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 2000
    batch_size: int = 128
    learning_rate: float = 5e-4
    # Decoupled weight decay (AdamW), for every method; not in the paper: without it the MLP fits
    # inputs the task does not depend on (measured in reports/learning-stack.md).
    weight_decay: float = 1.0


@dataclass(frozen=True)
class PolicyConfig:
    hidden: tuple[int, ...] = (256, 256)  # MLP head widths (the paper: [256, 256])
    attention_width: int = 256
    attention_heads: int = 4
    # Proprioception every policy sees besides its representation, always with the number of
    # keyframes reached so far: "gripper" (finger opening, as ARM and C2F-ARM give) or
    # "pose+gripper" (also the end-effector pose). The pose let rollouts drift off the demos'
    # states: see the README's "Learning stack" section.
    proprio: str = "gripper"
    scratch_image_size: int = 128  # input side of the CNNs trained from scratch
    scratch_width: int = 32  # their first layer's channels


@dataclass(frozen=True)
class WhatConfig:
    # Frozen embeddings (slot and flat alike) are projected onto this many principal components
    # fitted on the training frames, inside the policy; 0 keeps them whole. See the README.
    pca_dims: int = 4
    # How the frozen encoders do their sums (pocr_bench.what.encoder.Numerics): "fp32" (exact)
    # or "bf16" (autocast, on devices with native bf16 only), NHWC tensors or not, images per
    # forward pass, BatchNorm folded or not. Each choice but the reference changes the
    # floating-point sums slightly; see the README's "Slot encoding speed".
    precision: str = field(default="fp32", metadata=ADDED_LATER)
    channels_last: bool = field(default=False, metadata=ADDED_LATER)
    encoder_batch: int = field(default=64, metadata=ADDED_LATER)
    fold_batchnorm: bool = field(default=False, metadata=ADDED_LATER)

    def numerics(self):
        from .what.encoder import Numerics

        return Numerics(self.precision, self.channels_last, self.encoder_batch, self.fold_batchnorm)


@dataclass(frozen=True)
class EvaluationConfig:
    every: int = 500  # evaluate every this many gradient steps, and at the end
    episodes: int = 10  # rollouts of an intermediate evaluation
    final_episodes: int = 10  # rollouts of the last evaluation (the one the tables' CIs use)
    # Rollouts stepped side by side, each in its own env, their frames encoded in one call per
    # encoder (the slots of all of them together): on a GPU one large batch instead of many
    # small ones. A batch of another size may round the encoders' sums differently, so the
    # choice is hashed; on this project's CPU it buys no speed (see the README's "Rollouts").
    parallel_episodes: int = field(default=1, metadata=ADDED_LATER)


@dataclass(frozen=True)
class ComputeConfig:
    # Torch threads per run, the same in-process, on local workers and on Ray: a result must
    # not depend on how the run was started (thread counts change floating-point sums).
    threads: int = 1
    device: str = "cpu"  # "cpu" or "cuda" (training, frozen encoders and the where pipeline)


@dataclass(frozen=True)
class RunConfig:
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    where: WhereConfig = field(default_factory=WhereConfig)
    what: WhatConfig = field(default_factory=WhatConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    compute: ComputeConfig = field(default_factory=ComputeConfig)

    def __post_init__(self):
        check_config(self)

    def to_dict(self) -> dict:
        return asdict(self)

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(hashed_dict(self), sort_keys=True).encode()).hexdigest()[:16]


# Below 32 pixels the objects' masks vanish (at 16, no training frame of pick_up_cup kept one
# valid slot), so no slot method can train on the frames.
IMAGE_SIZES = (32, 1024)
MAX_THREADS = 256  # torch's per-run threads; far beyond any machine's cores is a typo

CHOICES = {
    "policy.proprio": ("gripper", "pose+gripper"),
    "compute.device": ("cpu", "cuda"),
    "what.precision": ("fp32", "bf16"),
}
# Every size a run allocates by, with the range it may take: far past the top is a typo that
# would otherwise end in an allocation failure deep inside torch.
SIZES = {
    "data.demos": (1, 10_000),  # a collection's attempts (3 per demo) stay below SEED_STRIDE
    "train.steps": (1, 10**8),
    "train.batch_size": (1, 65_536),
    "policy.attention_width": (1, 8192),
    "policy.attention_heads": (1, 256),
    "policy.scratch_image_size": (16, 1024),
    "policy.scratch_width": (1, 1024),
    "evaluation.every": (1, 10**8),
    "evaluation.episodes": (1, SEED_STRIDE),  # its seeds stay in the evaluation's block
    "evaluation.final_episodes": (1, SEED_STRIDE),
    "evaluation.parallel_episodes": (1, 256),
    "what.encoder_batch": (1, 65_536),
    "what.pca_dims": (0, 65_536),
    "where.num_slots": (1, 256),
}
MAX_HIDDEN = (16, 65_536)  # policy.hidden: at most this many layers, each at most this wide


def check_config(config: RunConfig) -> None:
    """Values no run can use fail here, naming the key."""
    flat = flatten(config)
    for key, allowed in CHOICES.items():
        if flat[key] not in allowed:
            raise UsageError(f"{key} = {flat[key]!r}: choose one of {', '.join(allowed)}")
    for key, (low, high) in SIZES.items():
        if not low <= flat[key] <= high:
            raise UsageError(f"{key} = {flat[key]!r}: must be in {low}..{high:,}")
    if not (math.isfinite(config.train.learning_rate) and config.train.learning_rate > 0):
        raise UsageError(f"train.learning_rate = {config.train.learning_rate!r}: must be a positive number")
    if not (math.isfinite(config.train.weight_decay) and config.train.weight_decay >= 0):
        raise UsageError(f"train.weight_decay = {config.train.weight_decay!r}: must be a number >= 0")
    hidden = config.policy.hidden
    if not hidden or min(hidden) < 1 or len(hidden) > MAX_HIDDEN[0] or max(hidden) > MAX_HIDDEN[1]:
        raise UsageError(
            f"policy.hidden = {hidden!r}: needs 1..{MAX_HIDDEN[0]} widths, each in 1..{MAX_HIDDEN[1]:,}"
        )
    if not IMAGE_SIZES[0] <= config.data.image_size <= IMAGE_SIZES[1]:
        raise UsageError(
            f"data.image_size = {config.data.image_size}: must be in {IMAGE_SIZES[0]}..{IMAGE_SIZES[1]}"
        )
    check_collection_seed(config.data.collection_seed, "data.collection_seed")
    where = config.where
    if where.feature_stride not in (8, 16, 32):
        raise UsageError(
            f"where.feature_stride = {where.feature_stride}: must be 8, 16 or 32 (the encoder's feature maps)"
        )
    for key in ("max_mask_overlap", "max_background_overlap"):
        if not 0 <= getattr(where, key) <= 1:
            raise UsageError(f"where.{key} = {getattr(where, key)!r}: must be a fraction in 0..1")
    if where.min_area < 0 or not (math.isfinite(where.position_weight) and where.position_weight >= 0):
        raise UsageError(
            f"where.min_area = {where.min_area}, where.position_weight = {where.position_weight!r}: must be >= 0"
        )
    if not 1 <= config.compute.threads <= MAX_THREADS:
        raise UsageError(f"compute.threads = {config.compute.threads}: must be in 1..{MAX_THREADS}")
    width, heads = config.policy.attention_width, config.policy.attention_heads
    if width % heads:
        raise UsageError(
            f"policy.attention_width = {width} is not a multiple of policy.attention_heads = {heads}: "
            "each head takes an equal share of the width"
        )


def flatten(config, prefix: str = "") -> dict[str, typing.Any]:
    """Dotted leaf keys -> values, e.g. {"train.steps": 2000, ...}."""
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        key = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            out |= flatten(value, key + ".")
        else:
            out[key] = value
    return out


def _parse(text: str, kind, key: str):
    """``text`` as a value of the annotated type ``kind``; one line naming the key when it is not."""
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and text.lower() in ("none", "null", "auto"):
            return None
        for option in (a for a in args if a is not type(None)):
            return _parse(text, option, key)
    if origin is tuple:
        parts = [p for p in text.replace(",", " ").split() if p]
        return tuple(_parse(p, args[0], key) for p in parts)
    try:
        if kind is bool:
            if text.lower() in ("true", "1", "yes", "on"):
                return True
            if text.lower() in ("false", "0", "no", "off"):
                return False
            raise ValueError
        if kind is int:
            return int(text)
        if kind is float:
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if kind is str:
            return text
    except ValueError:
        pass
    name = getattr(kind, "__name__", str(kind))
    raise UsageError(f"--set {key}={text}: expected {'a' if name[0] not in 'aeiou' else 'an'} {name}")


def with_overrides(config: RunConfig, assignments: typing.Iterable[str]) -> RunConfig:
    """``config`` with each ``KEY=VALUE`` (dotted key) applied, checked and typed."""
    for assignment in assignments:
        key, sep, text = assignment.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UsageError(f"--set {assignment!r}: expected KEY=VALUE, e.g. --set train.learning_rate=1e-3")
        config = _replace_leaf(config, key.split("."), text.strip(), key)
    check_config(config)
    return config


def _replace_leaf(node, path: list[str], text: str, key: str):
    hints = typing.get_type_hints(type(node))
    names = [f.name for f in dataclasses.fields(node)]
    head = path[0]
    if head not in names:
        where = key[: len(key) - len(".".join(path))].rstrip(".") or "the run configuration"
        raise UsageError(f"--set {key}: unknown setting {head!r} in {where}; known: {', '.join(names)}")
    child = getattr(node, head)
    if dataclasses.is_dataclass(child):
        if len(path) == 1:
            raise UsageError(
                f"--set {key}: {key} is a group; "
                f"set one of its keys: {', '.join(f.name for f in dataclasses.fields(child))}"
            )
        return dataclasses.replace(node, **{head: _replace_leaf(child, path[1:], text, key)})
    if len(path) > 1:
        raise UsageError(f"--set {key}: {'.'.join(key.split('.')[: -len(path) + 1])} is a value, not a group")
    return dataclasses.replace(node, **{head: _parse(text, hints[head], key)})
