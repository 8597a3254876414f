"""Slots: where + what composed into per-frame object tensors, and their on-disk cache.

For every frame of an episode the where pipeline binds masks to k slots; each bound slot's input
to the what encoder is the frame multiplied by the slot's binary mask. All slots of all frames
of a dataset are encoded in large batches. Results are cached under a key made of the dataset
file's content hash and the full where/what configuration, written atomically, and verified by
a checksum when read back (a damaged file is rebuilt).
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import os
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from .. import what as encoders
from ..assets import cache_dir
from ..demos.reader import read_demos
from ..io import atomic_path, file_digest
from ..registry import ENCODERS, SEGMENTERS, plugin_label
from ..what import weights as W
from ..what.encoder import Numerics
from ..where import features as descriptors
from ..where import reads_ground_truth
from ..where.binding import location_features
from ..where.pipeline import WhereConfig, WherePipeline, make_segmenter
from ..where.screening import background_model_for

CACHE_VERSION = 3
CACHED_LOCATIONS = ("bbox", "centroid")  # a cached encoding serves every location variant


def _reference_numerics() -> "Numerics":
    """The encoder numerics every earlier cache was made with."""
    return Numerics()


@dataclass(frozen=True)
class SlotConfig:
    where: WhereConfig = field(default_factory=WhereConfig)
    what: str = "effnet"
    location: str = "bbox"
    numerics: "Numerics" = field(default_factory=_reference_numerics)
    device: str = "cpu"  # where the segmenter's features and the encoder run (compute.device)

    def key(self) -> str:
        # The location is left out: the cache holds every kind (see CACHED_LOCATIONS). The
        # encoder's numerics and the device are named only when they are not the reference (a
        # GPU's sums differ from a CPU's), so the caches made before they could be chosen stay valid.
        fields = {k: v for k, v in asdict(self).items() if k not in ("location", "numerics", "device")}
        fields |= _not_reference(self.what, self.numerics, self.device)
        text = json.dumps({"version": CACHE_VERSION, **fields}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _not_reference(what: str, numerics: "Numerics", device: str) -> dict[str, str]:
    """How an encoding's sums differ from the reference every earlier cache was made with: the
    numerics that apply to ``what``'s encoder and a device other than the CPU. Empty for the
    reference, so the keys of those caches stay as they were."""
    differs = {}
    if what not in SLOT_VIEWS and (tag := encoders.effective_numerics(what, numerics).tag()):
        differs["numerics"] = tag  # a view has no frozen encoder whose sums could differ
    if device != "cpu":
        differs["device"] = device
    if what not in SLOT_VIEWS and (plugin := plugin_label(ENCODERS, what)):
        differs["plugin"] = plugin  # a plugin's new version may embed otherwise
    return differs


# "What"s learned with the policy keep a view of each slot instead of a frozen embedding.
SLOT_VIEWS = {"scratch": "masks", "crops": "crops"}
CROP_SIZE = 32


def encode_episode(
    pipeline,
    encoder,
    rgb: np.ndarray,
    seg: np.ndarray | None,
    location: str | tuple[str, ...],
    view: str | None = None,
    proposals: list[np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Bind and encode one episode's frames in order (binding tracks objects through time);
    ``location`` may name several kinds (then ``locations_<kind>`` for each); ``proposals``: the
    segmenter's masks of each frame, when already known (see :class:`ProposalCache`)."""
    pipeline.new_episode()
    bindings = [
        pipeline(
            frame, None if seg is None else seg[t], proposals=None if proposals is None else proposals[t]
        )
        for t, frame in enumerate(rgb)
    ]
    masks = np.stack([b.binding.masks for b in bindings])  # (T, k, H, W)
    valid = np.stack([b.binding.valid for b in bindings])  # (T, k)
    return slot_arrays(encoder, rgb, masks, valid, location, view)


def slot_arrays(
    encoder,
    rgb: np.ndarray,
    masks: np.ndarray,
    valid: np.ndarray,
    location: str | tuple[str, ...],
    view: str | None = None,
) -> dict[str, np.ndarray]:
    """(T, H, W, 3) frames and their bound (T, k, H, W) masks -> the slot arrays of the cache:
    ``locations`` of one kind, or ``locations_<kind>`` for each of several."""
    out = {"embeddings": encode_slots(encoder, rgb, masks, valid), "valid": valid}
    for kind in (location,) if isinstance(location, str) else location:
        locations = np.stack([location_features(m, v, kind) for m, v in zip(masks, valid)]).astype(np.float32)
        out["locations" if isinstance(location, str) else f"locations_{kind}"] = locations
    if view == "masks":
        out["masks"] = masks & valid[..., None, None]
    elif view == "crops":
        out["crops"] = object_crops(rgb, masks, valid)
    return out


def encode_slots(encoder, rgb: np.ndarray, masks: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(T, H, W, 3) frames, (T, k, H, W) masks, (T, k) valid -> (T, k, D) embeddings of every valid
    slot's masked frame, all encoded in one batched call (empty slots stay zero; no encoder: D = 0)."""
    dim = 0 if encoder is None else encoder.output_dim
    embeddings = np.zeros(valid.shape + (dim,), dtype=np.float32)
    if dim and valid.any():
        frames, slots = np.nonzero(valid)
        inputs = rgb[frames] * masks[frames, slots][..., None].astype(rgb.dtype)
        embeddings[frames, slots] = encoder.encode(inputs).numpy()
    return embeddings


def object_crops(rgb: np.ndarray, masks: np.ndarray, valid: np.ndarray, size: int = CROP_SIZE) -> np.ndarray:
    """VIMA-style object crops: the square around each valid slot's bounding box, resized to
    ``size``; (T, k, size, size, 3) uint8, empty slots black."""
    crops = np.zeros(valid.shape + (size, size, 3), dtype=np.uint8)
    height, width = rgb.shape[1:3]
    for t, i in zip(*np.nonzero(valid)):
        ys, xs = np.nonzero(masks[t, i])
        if not len(ys):
            continue
        side = max(ys.max() - ys.min(), xs.max() - xs.min()) + 1
        cy, cx = (ys.max() + ys.min()) // 2, (xs.max() + xs.min()) // 2
        top, left = (
            np.clip(cy - side // 2, 0, max(height - side, 0)),
            np.clip(cx - side // 2, 0, max(width - side, 0)),
        )
        patch = rgb[t, top : top + side, left : left + side]
        crops[t, i] = cv2.resize(patch, (size, size), interpolation=cv2.INTER_AREA)
    return crops


def _checksum(arrays: dict[str, np.ndarray]) -> str:
    digest = hashlib.sha256()
    for key in sorted(arrays):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(arrays[key]).tobytes())
    return digest.hexdigest()


def save_cache(path: Path, arrays: dict[str, np.ndarray]) -> None:
    with atomic_path(path, suffix=".npz") as staging:
        np.savez(staging, __checksum__=np.array(_checksum(arrays)), **arrays)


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


def _threads() -> int:
    return torch.get_num_threads()


class _CachedEncoding:
    """Arrays computed once per (dataset content, configuration) and kept on disk."""

    kind = "encoding"

    def __init__(
        self,
        data_path: str | os.PathLike,
        config_key: str,
        cache_root: str | os.PathLike | None = None,
        weights_dir=None,
        models: tuple[str | None, ...] = (),
    ):
        """``models``: the weights entries the encoding is computed with (None for a part that
        loads none); their files' digests key the cache (see :func:`checkpoints_key`)."""
        self.data_path, self.weights_dir = Path(data_path), weights_dir
        self.digest = file_digest(self.data_path)
        root = Path(cache_root) if cache_root else cache_dir() / self.kind
        # The encoder's bytes depend on the thread count (the order of its sums), so it keys the
        # file: a cache built with 2 threads never serves a run configured for 1.
        checkpoints = checkpoints_key(models, weights_dir)
        self.path = root / (
            f"{self.data_path.stem}-{self.digest[:16]}-{config_key}{checkpoints and '-w' + checkpoints}"
            f"-t{_threads()}.npz"
        )
        self.rebuilt = False

    def load(self) -> dict[str, np.ndarray]:
        arrays = load_cache(self.path)
        if arrays is not None:
            return arrays

        # Parallel runs of one dataset wait for whichever started encoding it, then read its file.
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path.with_name(f".{self.path.name}.lock"), "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            arrays = load_cache(self.path)
            if arrays is None:
                arrays = self._compute()
                save_cache(self.path, arrays)
                self.rebuilt = True
        return arrays

    def _compute(self) -> dict[str, np.ndarray]:
        raise NotImplementedError


def checkpoints_key(models: tuple[str | None, ...], weights_dir=None) -> str:
    """The digests of the checkpoint files an encoding is computed with, short ("" for none):
    an encoding made with one checkpoint never serves a run under another ``--weights-dir``. A
    file that is not the one published or first used is refused here, in one line, so every
    command that encodes (run, explain, diagnose) refuses it as the run's row does."""
    names = sorted({name for name in models if name})
    if not names:
        return ""
    digests = {name: W.checkpoint_digests(name, weights_dir) for name in names}
    return hashlib.sha256(json.dumps(digests, sort_keys=True).encode()).hexdigest()[:16]


class FlatDataset(_CachedEncoding):
    """A whole-image encoder's features for every stored frame (the flat baselines)."""

    kind = "flat"

    def __init__(
        self,
        data_path,
        what: str,
        cache_root=None,
        weights_dir=None,
        numerics=None,
        device: str = "cpu",
    ):
        self.what, self.numerics, self.device = what, numerics or _reference_numerics(), device
        name = "-".join((what, *_not_reference(what, self.numerics, device).values()))
        super().__init__(
            data_path,
            hashlib.sha256(f"{CACHE_VERSION}-{name}".encode()).hexdigest()[:16],
            cache_root,
            weights_dir,
            models=(ENCODERS.get(what).weights,),
        )

    def _compute(self) -> dict[str, np.ndarray]:
        _, demos = read_demos(self.data_path)
        encoder = encoders.build_encoder(self.what, self.weights_dir, self.device, self.numerics)
        return {
            "features": np.concatenate([encoder.encode(d.rgb).numpy() for d in demos]),
            "episode": np.concatenate([np.full(len(d.rgb), i) for i, d in enumerate(demos)]),
        }


class ProposalCache(_CachedEncoding):
    """A segmenter's masks for every stored frame of a demo file, computed once and shared.

    The segmenter is the costly part of the where step (the weight-free one: about 170 ms a
    frame, against 2 ms for screening, NMS and binding together), and its masks depend on
    nothing but the frame and the segmenter itself. So every "what" and every screening setting
    over the same segmenter encodes from this one set; their slot caches are bit for bit what
    segmenting each frame again gives. Ground truth is not cached: its masks are the
    segmentation image itself.
    """

    kind = "proposals"

    def __init__(self, data_path, key: str, segmenter, cache_root=None, weights_dir=None, demos=None):
        """``key``: :func:`proposal_key` of the segmenter."""
        self.segmenter, self._demos = segmenter, demos
        super().__init__(data_path, key, cache_root, weights_dir)

    def _compute(self) -> dict[str, np.ndarray]:
        _, demos = self._demos or read_demos(self.data_path)
        counts, packed = [], []
        for demo in demos:
            for t, frame in enumerate(demo.rgb):
                masks = self.segmenter.propose(frame, demo.seg[t])
                counts.append(len(masks))
                packed.append(np.packbits(masks, axis=-1))
        height, width = demos[0].rgb.shape[1:3]
        return {
            "counts": np.array(counts, dtype=np.int64),
            "masks": np.concatenate(packed) if packed else np.zeros((0, height, (width + 7) // 8), np.uint8),
            "mask_width": np.array(width),
        }

    def episodes(self, lengths: list[int]) -> list[list[np.ndarray]]:
        """The masks of each frame, episode by episode (``lengths``: each episode's frame count)."""
        arrays = self.load()
        if arrays["counts"].sum() != len(arrays["masks"]) or len(arrays["counts"]) != sum(lengths):
            arrays = self._compute()  # a file that does not fit its key's demo file: made again
            save_cache(self.path, arrays)
        counts, packed, width = arrays["counts"], arrays["masks"], int(arrays["mask_width"])
        ends = np.cumsum(counts)
        frames = [
            np.unpackbits(packed[end - count : end], axis=-1, count=width).astype(bool)
            for count, end in zip(counts, ends)
        ]
        starts = np.cumsum([0, *lengths])
        return [frames[a:b] for a, b in zip(starts[:-1], starts[1:])]


def shared_proposals(
    data_path, segmenter_name: str, segmenter, cache_root, weights_dir, demos: tuple
) -> list[list[np.ndarray]] | None:
    """The segmenter's masks of every frame of the demo file, episode by episode, from the
    :class:`ProposalCache` under ``cache_root`` (made there if missing); None for a segmenter
    whose masks are not cached. ``demos``: the file, already read."""
    key = proposal_key(segmenter_name, segmenter, weights_dir)
    if key is None:
        return None
    cache = ProposalCache(data_path, key, segmenter, cache_root, weights_dir, demos)
    return cache.episodes([len(d.rgb) for d in demos.demos])


def proposal_key(segmenter_name: str, segmenter, weights_dir=None) -> str | None:
    """What a segmenter's masks depend on besides the frame: its name, its settings and its
    checkpoint's bytes. None for a segmenter that cannot be named so (no ``config``) or that
    reads the ground truth (nothing to save)."""
    settings = getattr(segmenter, "config", None)
    if reads_ground_truth(segmenter_name) or settings is None or not dataclasses.is_dataclass(settings):
        return None
    weights = SEGMENTERS.get(segmenter_name).weights
    checkpoints = {}
    if weights:
        checkpoints = W.checkpoint_digests(weights, weights_dir)
    text = json.dumps(
        {
            "version": CACHE_VERSION,
            "kind": "proposals",
            "segmenter": segmenter_name,
            "settings": asdict(settings),
            "checkpoints": checkpoints,
            **({"plugin": plugin} if (plugin := plugin_label(SEGMENTERS, segmenter_name)) else {}),
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


class SlotDataset(_CachedEncoding):
    """Slot tensors for every stored frame of a demo file, computed once and cached."""

    kind = "slots"

    def __init__(
        self,
        data_path,
        config: SlotConfig,
        cache_root=None,
        weights_dir=None,
        demos: tuple | None = None,
        share_proposals: bool = True,
    ):
        """``demos``: ``read_demos(data_path)`` when the caller has already read the file.
        ``share_proposals``: take the segmenter's masks from the shared :class:`ProposalCache`
        (False segments every frame again: what the shared masks must reproduce, tested)."""
        self.config, self._demos, self._representation = config, demos, None
        self.share_proposals = share_proposals
        # The descriptor depends on which checkpoints are present, so it is part of the key.
        descriptor = descriptors.descriptor_name(config.where.feature_stride, weights_dir)
        key = hashlib.sha256(f"{config.key()}-{descriptor}".encode()).hexdigest()[:16]
        models = (
            None if config.what in SLOT_VIEWS else ENCODERS.get(config.what).weights,
            SEGMENTERS.get(config.where.segmenter).weights,
            descriptors.descriptor_weights(descriptor),
        )
        super().__init__(data_path, key, cache_root, weights_dir, models)

    def _read(self) -> tuple:
        if self._demos is None:
            self._demos = read_demos(self.data_path)
        return self._demos

    @property
    def representation(self) -> "SlotRepresentation":
        """The fitted pipeline that encodes this file, built once (rollouts reuse it)."""
        if self._representation is None:
            self._representation = SlotRepresentation.from_demos(
                self.data_path, self.config, self.weights_dir, self.digest, self._read()
            )
        return self._representation

    def _compute(self) -> dict[str, np.ndarray]:
        _, demos = self._read()
        proposals = self._proposals()
        parts = [
            self.representation.episode(
                d.rgb, d.seg, CACHED_LOCATIONS, None if proposals is None else proposals[i]
            )
            for i, d in enumerate(demos)
        ]
        out = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
        out["episode"] = np.concatenate([np.full(len(d.rgb), i) for i, d in enumerate(demos)])
        if "masks" in out:  # a bit per pixel on disk
            out["mask_width"] = np.array(out["masks"].shape[-1])
            out["masks"] = np.packbits(out["masks"], axis=-1)
        return out

    def _proposals(self) -> list[list[np.ndarray]] | None:
        """The segmenter's masks of every frame from the shared :class:`ProposalCache` (None
        when the segmenter's are not cached)."""
        if not self.share_proposals:
            return None
        segmenter = self.representation.pipeline.segmenter
        return shared_proposals(
            self.data_path,
            self.config.where.segmenter,
            segmenter,
            self.path.parent,
            self.weights_dir,
            self._read(),
        )

    def load(self) -> dict[str, np.ndarray]:
        arrays = super().load()
        location = self.config.location
        cached = {kind: arrays.pop(f"locations_{kind}") for kind in CACHED_LOCATIONS}
        arrays["locations"] = (
            cached[location]
            if location in cached
            else np.zeros(arrays["valid"].shape + (0,), dtype=np.float32)
        )
        if "mask_width" in arrays:
            arrays["masks"] = np.unpackbits(
                arrays["masks"], axis=-1, count=int(arrays.pop("mask_width"))
            ).astype(bool)
        return arrays


class SlotRepresentation:
    """The where + what pipeline of one task, fitted from its demos; also used online in rollouts."""

    def __init__(self, pipeline, encoder, location: str, view: str | None, objects: dict[int, str]):
        """``objects``: the demo file's segmentation id -> object name, the ids the pipeline's
        reference frame uses (a variant of the task numbers its objects otherwise)."""
        self.pipeline, self.encoder, self.location, self.view = pipeline, encoder, location, view
        self.objects = dict(objects)

    @classmethod
    def from_demos(
        cls,
        data_path,
        config: SlotConfig,
        weights_dir=None,
        digest: str | None = None,
        demos: tuple | None = None,
        segmenter=None,
    ) -> "SlotRepresentation":
        """``demos``: ``read_demos(data_path)`` when the caller has already read the file;
        ``segmenter``: one already built for ``config.where`` (default: built here)."""
        attrs, demos = demos or read_demos(data_path)
        objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
        robot_id = next(k for k, v in objects.items() if v == "robot")
        where = config.where
        descriptor, featurize = descriptors.dense_featurizer(where.feature_stride, weights_dir, config.device)
        background = None
        if where.screens:
            background = background_model_for(
                attrs["task"],
                demos,
                featurize,
                cache_dir(),
                # The screening model is fitted on the descriptor's features: its checkpoint keys it.
                f"{descriptor}-{digest or file_digest(data_path)}"
                f"-w{checkpoints_key((descriptors.descriptor_weights(descriptor),), weights_dir)}",
            )[0]
        pipeline = WherePipeline(
            where,
            segmenter or make_segmenter(where, robot_id, weights_dir),
            featurize,
            background,
            demos[0].rgb[0],
            demos[0].seg[0],
        )
        view = SLOT_VIEWS.get(config.what)
        encoder = (
            None if view else encoders.build_encoder(config.what, weights_dir, config.device, config.numerics)
        )
        return cls(pipeline, encoder, config.location, view, objects)

    def episode(
        self,
        rgb: np.ndarray,
        seg: np.ndarray | None,
        location: str | tuple[str, ...] | None = None,
        proposals: list[np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]:
        return encode_episode(
            self.pipeline, self.encoder, rgb, seg, location or self.location, self.view, proposals
        )

    def observe(
        self, rgb: np.ndarray, seg: np.ndarray | None, previous: list, proposals=None, rebind=None
    ) -> tuple[dict[str, np.ndarray], list]:
        """The slots of N frames of N episodes stepped side by side: (N, H, W, 3) frames, their
        segmentation, and each episode's previous binding (None at its start) -> the slot arrays
        (leading N) and each frame's where decisions. The frames' dense features are computed in
        one call and all their slots encoded in another, as training encodes an episode's frames.
        A counterfactual replay (:mod:`pocr_bench.learn.replay`) gives each frame's ``proposals``
        instead of the segmenter's, or ``rebind(frame, seg)`` to replace the binding."""
        features = self.pipeline.featurize(rgb)
        frames = [
            self.pipeline.frame(
                rgb[i],
                None if seg is None else seg[i],
                previous[i],
                features[i],
                None if proposals is None else proposals[i],
            )
            for i in range(len(rgb))
        ]
        if rebind is not None:
            frames = [rebind(frame, seg[i]) for i, frame in enumerate(frames)]
        masks = np.stack([f.binding.masks for f in frames])
        valid = np.stack([f.binding.valid for f in frames])
        return slot_arrays(self.encoder, rgb, masks, valid, self.location, self.view), frames
