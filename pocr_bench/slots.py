"""Slots: where + what composed into per-frame object tensors, and their on-disk cache.

For every frame of an episode the where pipeline binds masks to k slots; each bound slot's input
to the what encoder is the frame multiplied by the slot's binary mask. All slots of all frames
of a dataset are encoded in large batches. Results are cached under a key made of the dataset
file's content hash and the full where/what configuration, written atomically, and verified by
a checksum when read back (a damaged file is rebuilt).
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .where.binding import location_features
from .where.pipeline import WhereConfig

CACHE_VERSION = 1


@dataclass(frozen=True)
class SlotConfig:
    where: WhereConfig = field(default_factory=WhereConfig)
    what: str = "effnet"
    location: str = "bbox"

    def key(self) -> str:
        text = json.dumps({"version": CACHE_VERSION, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def encode_episode(pipeline, encoder, rgb: np.ndarray, seg: np.ndarray | None, location: str) -> dict[str, np.ndarray]:
    """Bind and encode one episode's frames in order (binding tracks objects through time)."""
    pipeline.new_episode()
    bindings = [pipeline(frame, None if seg is None else seg[t]) for t, frame in enumerate(rgb)]
    masks = np.stack([b.binding.masks for b in bindings])            # (T, k, H, W)
    valid = np.stack([b.binding.valid for b in bindings])            # (T, k)
    locations = np.stack([location_features(m, v, location) for m, v in zip(masks, valid)])
    return {"embeddings": encode_slots(encoder, rgb, masks, valid), "locations": locations.astype(np.float32), "valid": valid}


def encode_slots(encoder, rgb: np.ndarray, masks: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(T, H, W, 3) frames, (T, k, H, W) masks, (T, k) valid -> (T, k, D) embeddings of every valid
    slot's masked frame, all encoded in one batched call (empty slots stay zero)."""
    embeddings = np.zeros(valid.shape + (encoder.output_dim,), dtype=np.float32)
    if encoder.output_dim and valid.any():
        frames, slots = np.nonzero(valid)
        inputs = rgb[frames] * masks[frames, slots][..., None].astype(rgb.dtype)
        embeddings[frames, slots] = encoder.encode(inputs).numpy()
    return embeddings


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for key in sorted(arrays):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(arrays[key]).tobytes())
    return digest.hexdigest()


def save_cache(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_name(f".{path.name}.tmp-{os.getpid()}.npz")
    np.savez(staging, __checksum__=np.array(_checksum(arrays)), **arrays)
    os.replace(staging, path)


def load_cache(path: Path) -> dict[str, np.ndarray] | None:
    """The cached arrays, or None when the file is missing or fails its checksum."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files if k != "__checksum__"}
            stored = str(data["__checksum__"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    return arrays if stored == _checksum(arrays) else None


class _CachedEncoding:
    """Arrays computed once per (dataset content, configuration) and kept on disk."""

    kind = "encoding"

    def __init__(self, data_path: str | os.PathLike, config_key: str, cache_root: str | os.PathLike | None = None, weights_dir=None):
        from .assets import cache_dir
        from .segcheck import file_digest

        self.data_path, self.weights_dir = Path(data_path), weights_dir
        self.digest = file_digest(self.data_path)
        root = Path(cache_root) if cache_root else cache_dir() / self.kind
        self.path = root / f"{self.data_path.stem}-{self.digest[:16]}-{config_key}.npz"
        self.rebuilt = False

    def load(self) -> dict[str, np.ndarray]:
        arrays = load_cache(self.path)
        if arrays is None:
            arrays = self._compute()
            save_cache(self.path, arrays)
            self.rebuilt = True
        return arrays

    def _compute(self) -> dict[str, np.ndarray]:
        raise NotImplementedError


class FlatDataset(_CachedEncoding):
    """A whole-image encoder's features for every stored frame (the flat baselines)."""

    kind = "flat"

    def __init__(self, data_path, what: str, cache_root=None, weights_dir=None):
        self.what = what
        super().__init__(data_path, hashlib.sha256(f"{CACHE_VERSION}-{what}".encode()).hexdigest()[:16], cache_root, weights_dir)

    def _compute(self) -> dict[str, np.ndarray]:
        from .segcheck import read_demos
        from .what import build_encoder

        _, demos = read_demos(self.data_path)
        encoder = build_encoder(self.what, self.weights_dir)
        return {
            "features": np.concatenate([encoder.encode(d.rgb).numpy() for d in demos]),
            "episode": np.concatenate([np.full(len(d.rgb), i) for i, d in enumerate(demos)]),
        }


class SlotDataset(_CachedEncoding):
    """Slot tensors for every stored frame of a demo file, computed once and cached."""

    kind = "slots"

    def __init__(self, data_path, config: SlotConfig, cache_root=None, weights_dir=None):
        from .where.features import descriptor_name

        self.config = config
        # The descriptor depends on which checkpoints are present, so it is part of the key.
        key = hashlib.sha256(f"{config.key()}-{descriptor_name(config.where.feature_stride, weights_dir)}".encode()).hexdigest()[:16]
        super().__init__(data_path, key, cache_root, weights_dir)

    def _compute(self) -> dict[str, np.ndarray]:
        from .segcheck import read_demos

        _, demos = read_demos(self.data_path)
        representation = SlotRepresentation.from_demos(self.data_path, self.config, self.weights_dir, self.digest)
        parts = [representation.episode(d.rgb, d.seg) for d in demos]
        out = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        out["episode"] = np.concatenate([np.full(len(d.rgb), i) for i, d in enumerate(demos)])
        return out


class SlotRepresentation:
    """The where + what pipeline of one task, fitted from its demos; also used online in rollouts."""

    def __init__(self, pipeline, encoder, location: str):
        self.pipeline, self.encoder, self.location = pipeline, encoder, location

    @classmethod
    def from_demos(cls, data_path, config: SlotConfig, weights_dir=None, digest: str | None = None) -> "SlotRepresentation":
        from .assets import cache_dir
        from .segcheck import background_model_for, file_digest, read_demos
        from .what import build_encoder
        from .where.features import dense_featurizer
        from .where.pipeline import WherePipeline, make_segmenter

        attrs, demos = read_demos(data_path)
        objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
        robot_id = next(k for k, v in objects.items() if v == "robot")
        where = config.where
        descriptor, featurize = dense_featurizer(where.feature_stride, weights_dir)
        background = None
        if where.screens:
            background = background_model_for(attrs["task"], demos, featurize, cache_dir(), f"{descriptor}-{digest or file_digest(data_path)}")[0]
        pipeline = WherePipeline(where, make_segmenter(where, robot_id, weights_dir), featurize, background, demos[0].rgb[0], demos[0].seg[0])
        return cls(pipeline, build_encoder(config.what, weights_dir), config.location)

    def episode(self, rgb: np.ndarray, seg: np.ndarray | None) -> dict[str, np.ndarray]:
        return encode_episode(self.pipeline, self.encoder, rgb, seg, self.location)

    def new_episode(self) -> None:
        self.pipeline.new_episode()

    def step(self, rgb: np.ndarray, seg: np.ndarray | None) -> dict[str, np.ndarray]:
        """One frame of the current episode (binding continues from the previous frame)."""
        frame = self.pipeline(rgb, seg)
        binding = frame.binding
        locations = location_features(binding.masks, binding.valid, self.location)
        embeddings = encode_slots(self.encoder, rgb[None], binding.masks[None], binding.valid[None])[0]
        return {"embeddings": embeddings, "locations": locations.astype(np.float32), "valid": binding.valid, "frame": frame}
