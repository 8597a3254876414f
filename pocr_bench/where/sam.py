"""Segment Anything as the "where" mask proposer (``SamAutomaticMaskGenerator``).

The checkpoint is an official SAM state dict from the weights folder (``sam_vit_b_01ec64.pth``,
``sam_vit_l_0b3195.pth`` or ``sam_vit_h_4b8939.pth``), read with ``weights_only=True``. SAM
encodes every image at 1024×1024 whatever its size, so it needs a GPU for anything but tests
(about 25 s per image for ViT-B on two CPU cores).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..errors import UsageError
from ..registry import SEGMENTERS
from ..what import weights as W

VARIANTS = ("vit_b", "vit_l", "vit_h")
OUTPUT_MODES = ("binary_mask", "uncompressed_rle", "coco_rle")


@dataclass(frozen=True)
class SamConfig:
    """Every ``SamAutomaticMaskGenerator`` parameter (same names and defaults), plus the model."""

    variant: str = "vit_b"
    device: str | None = None  # None: cuda when available, else cpu
    points_per_side: int | None = 32
    points_per_batch: int = 64
    pred_iou_thresh: float = 0.88
    stability_score_thresh: float = 0.95
    stability_score_offset: float = 1.0
    box_nms_thresh: float = 0.7
    crop_n_layers: int = 0
    crop_nms_thresh: float = 0.7
    crop_overlap_ratio: float = 512 / 1500
    crop_n_points_downscale_factor: int = 1
    point_grids: tuple | None = None  # explicit (n, 2) point grids in 0..1, one per crop layer
    min_mask_region_area: int = 0
    output_mode: str = "binary_mask"

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise UsageError(f"unknown SAM variant {self.variant!r}; choose one of: {', '.join(VARIANTS)}")
        if self.output_mode not in OUTPUT_MODES:
            raise UsageError(
                f"unknown SAM output_mode {self.output_mode!r}; choose one of: {', '.join(OUTPUT_MODES)}"
            )
        if (self.points_per_side is None) == (self.point_grids is None):
            raise UsageError("SAM needs exactly one of points_per_side and point_grids")

    @property
    def weights_name(self) -> str:
        return f"sam_{self.variant}"

    def generator_kwargs(self) -> dict:
        kwargs = asdict(self)
        del kwargs["variant"], kwargs["device"]
        if self.point_grids is not None:
            kwargs["point_grids"] = [np.asarray(g, dtype=np.float64) for g in self.point_grids]
        return kwargs


@SEGMENTERS.register("sam", weights=SamConfig().weights_name, proposes_background=True)
class SamSegmenter:
    """Proposes object masks for an RGB frame with SAM's automatic mask generator."""

    @classmethod
    def from_config(cls, config, robot_id: int | None = None, weights_dir=None) -> "SamSegmenter":
        return cls(SamConfig(), weights_dir=weights_dir)

    def __init__(self, config: SamConfig | None = None, weights_dir=None):
        # start-up: every where module is imported to list the segmenters; SAM loads when built
        import torch  # noqa: PLC0415
        from segment_anything import SamAutomaticMaskGenerator, sam_model_registry  # noqa: PLC0415

        self.config = config or SamConfig()
        name = self.config.weights_name
        path = W.checkpoint_path(name, weights_dir)
        state_dict = W.load_checkpoint(name, weights_dir)
        model = sam_model_registry[self.config.variant]()
        W.strict_load(model, state_dict, name, path)
        del state_dict
        device = self.config.device or ("cuda" if torch.cuda.is_available() else "cpu")
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.generator = SamAutomaticMaskGenerator(self.model, **self.config.generator_kwargs())

    def generate(self, rgb: np.ndarray) -> list[dict]:
        """The generator's records (segmentation, area, bbox, predicted_iou, ...), largest area first."""
        import torch  # noqa: PLC0415 (start-up: as in __init__)

        rgb = _check_rgb(rgb)
        with torch.no_grad():
            records = self.generator.generate(rgb)
        return sorted(records, key=lambda r: -int(r["area"]))

    def propose(self, rgb: np.ndarray, seg: np.ndarray | None = None) -> np.ndarray:
        """Bool masks (M, H, W) for a uint8 (H, W, 3) frame, largest first; (0, H, W) if none.

        `seg` is accepted for a common segmenter signature and ignored.
        """
        rgb = _check_rgb(rgb)
        height, width = rgb.shape[:2]
        masks = [self._decode(r["segmentation"]) for r in self.generate(rgb)]
        if not masks:
            return np.zeros((0, height, width), dtype=bool)
        return np.stack(masks).astype(bool, copy=False)

    def _decode(self, segmentation) -> np.ndarray:
        if self.config.output_mode == "binary_mask":
            return np.asarray(segmentation, dtype=bool)
        if self.config.output_mode == "uncompressed_rle":
            from segment_anything.utils.amg import rle_to_mask  # noqa: PLC0415 (start-up: as in __init__)

            return rle_to_mask(segmentation).astype(bool)
        from pycocotools import mask as mask_utils  # noqa: PLC0415 (optional: for coco_rle output only)

        return mask_utils.decode(segmentation).astype(bool)


def _check_rgb(rgb) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an RGB image of shape (H, W, 3), got {rgb.shape}")
    if rgb.dtype != np.uint8:
        rgb = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(rgb)
