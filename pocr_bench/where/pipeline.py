"""The where pipeline: propose masks, screen out background, NMS, bind to k reference slots."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import UsageError
from ..fields import Checked, ranged
from ..registry import SEGMENTERS
from . import screens
from .binding import Binding, SlotBinder, describe
from .nms import suppress
from .screening import BackgroundModel, Featurizer


@dataclass(frozen=True)
class WhereConfig(Checked):
    section = "where"

    segmenter: str = "gt"
    num_slots: int = ranged(10, 1, 256)
    # Screening is for segmenters that propose background regions; ground truth has none.
    screening: bool | None = None
    max_mask_overlap: float = ranged(0.3, 0.0, 1.0)  # fractions
    max_background_overlap: float = ranged(0.5, 0.0, 1.0)
    min_area: int = 8
    position_weight: float = 0.3
    include_robot: bool = True
    # EfficientNet-Lite0 feature map used for ROI pooling and screening: stride 8 (40 channels,
    # 28x28) keeps a 20-pixel object apart from the gripper holding it; stride 16 blurs them.
    feature_stride: int = 8

    def check(self):
        SEGMENTERS.get(self.segmenter)  # an unknown name is one line naming the choices
        if self.feature_stride not in (8, 16, 32):
            raise UsageError(
                f"where.feature_stride = {self.feature_stride}: must be 8, 16 or 32 (the encoder's feature maps)"
            )
        if self.min_area < 0 or not (math.isfinite(self.position_weight) and self.position_weight >= 0):
            raise UsageError(
                f"where.min_area = {self.min_area}, where.position_weight = {self.position_weight!r}: must be >= 0"
            )

    @property
    def screens(self) -> bool:
        return screens(self.segmenter) if self.screening is None else self.screening


def make_segmenter(config: WhereConfig, robot_id: int | None = None, weights_dir=None):
    return SEGMENTERS.get(config.segmenter).target.from_config(config, robot_id, weights_dir)


@dataclass
class FrameSlots:
    """Everything the where pipeline decided for one frame (what the debugger shows)."""

    binding: Binding
    proposals: np.ndarray  # (M, H, W) all proposed masks
    background: np.ndarray | None  # (H, W) screened-out pixels
    screened_out: list[int]  # proposals dropped for lying on the background
    suppressed: list[int]  # proposals dropped by NMS for overlapping a kept mask (or too small)
    kept: list[int]  # proposals that reached binding, in binding order
    seconds: dict = field(default_factory=dict)


class WherePipeline:
    def __init__(
        self,
        config: WhereConfig,
        segmenter,
        featurize: Featurizer,
        background: BackgroundModel | None,
        reference_rgb: np.ndarray,
        reference_seg: np.ndarray | None = None,
    ):
        self.config, self.segmenter, self.featurize, self.background = (
            config,
            segmenter,
            featurize,
            background,
        )
        if config.screens and background is None:
            raise ValueError("screening is on but no background model was given")
        reference = self._candidates(reference_rgb, reference_seg)
        # A slot is only ever bound if it has a reference mask, so slots beyond the reference
        # frame's masks would stay empty in every frame: they are left out (k <= num_slots).
        self.num_slots = min(config.num_slots, max(1, len(reference["kept"])))
        self.reference_masks = reference["proposals"][reference["kept"][: self.num_slots]]
        self.reference_seg = reference_seg  # what the reference slots show, for failure attribution
        self.binder = SlotBinder(
            reference["features"][: self.num_slots], self.num_slots, config.position_weight
        )
        self.previous: Binding | None = None

    def new_episode(self) -> None:
        """Forget the previous frame: the next frame is bound to the reference slots afresh."""
        self.previous = None

    def _candidates(
        self,
        rgb: np.ndarray,
        seg: np.ndarray | None,
        features: np.ndarray | None = None,
        proposals: np.ndarray | None = None,
    ) -> dict:
        c = self.config
        seconds = {}
        if proposals is None:
            start = time.perf_counter()
            proposals = self.segmenter.propose(rgb, seg)
            seconds["segment"] = time.perf_counter() - start
        if features is None:
            start = time.perf_counter()
            features = self.featurize(rgb[None])[0]
            seconds["features"] = time.perf_counter() - start
        start = time.perf_counter()
        background = self.background.background_masks(features[None], rgb.shape[:2])[0] if c.screens else None
        nms = suppress(
            proposals,
            background,
            c.max_mask_overlap,
            c.max_background_overlap if c.screens else 1.0,
            c.min_area,
        )
        kept = np.asarray(nms.kept, dtype=np.int64)
        seconds["screen_nms"] = time.perf_counter() - start
        start = time.perf_counter()
        pooled, mask_centroids = describe(features, proposals, nms.boxes, kept)
        seconds["roi_pool"] = time.perf_counter() - start
        return {
            "proposals": proposals,
            "background": background,
            "nms": nms,
            "kept": kept,
            "features": pooled,
            "centroids": mask_centroids,
            "seconds": seconds,
        }

    def __call__(
        self,
        rgb: np.ndarray,
        seg: np.ndarray | None = None,
        features: np.ndarray | None = None,
        proposals: np.ndarray | None = None,
    ) -> FrameSlots:
        """Slots for the next frame of the current episode (call :meth:`new_episode` between
        episodes); ``proposals``: the segmenter's masks for this frame, when already known."""
        frame = self.frame(rgb, seg, self.previous, features, proposals)
        self.previous = frame.binding
        return frame

    def frame(
        self,
        rgb: np.ndarray,
        seg: np.ndarray | None,
        previous: Binding | None,
        features: np.ndarray | None = None,
        proposals: np.ndarray | None = None,
    ) -> FrameSlots:
        """Slots for a frame whose episode's previous frame was bound as ``previous`` (None: the
        episode's first frame); the pipeline itself is left as it was, so episodes stepped
        side by side can share it."""
        found = self._candidates(rgb, seg, features, proposals)
        start = time.perf_counter()
        binding = self.binder.bind(
            found["proposals"], found["features"], previous, found["centroids"], found["kept"]
        )
        found["seconds"]["binding"] = time.perf_counter() - start
        nms = found["nms"]
        return FrameSlots(
            binding,
            found["proposals"],
            found["background"],
            nms.screened,
            nms.suppressed + nms.too_small,
            nms.kept,
            found["seconds"],
        )


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every kernel, through the where pipeline's own
    calls on a tiny frame."""
    masks = np.zeros((2, 8, 8), dtype=bool)
    masks[0, 2:5, 3:6] = True
    masks[1, 4:8, 0:3] = True
    feature_map = np.ones((3, 2, 2), np.float32)
    background = BackgroundModel(np.eye(2, 3, dtype=np.float32), np.array([True, False]))
    nms = suppress(masks, background.background_masks(feature_map[None], (8, 8))[0])
    pooled, centroids = describe(feature_map, masks, nms.boxes, nms.kept)
    # The encoders' feature maps are channels-last: a layout numba compiles apart.
    describe(np.ascontiguousarray(feature_map.transpose(1, 2, 0)).transpose(2, 0, 1), masks)
    binder = SlotBinder(pooled, num_slots=2)
    binder.bind(masks, pooled, binder.bind(masks, pooled, None, centroids, nms.kept), centroids, nms.kept)
