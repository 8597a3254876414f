"""One episode's ``.rrd`` file: the shared logging of cameras, slots, robot, objects and actions."""

from __future__ import annotations

import copy
import errno
import os
import shutil
import uuid
from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from ..errors import UsageError
from ..io import atomic_path, remove_stale_staging, staging_path
from ..learn.attribution import describe_error
from ..where.binding import location_features
from ..where.metrics import SEGMENTATION_MISS, SlotError, gt_masks, labels_from_masks
from . import layout

JPEG_QUALITY = 75  # at 128² under 2 KB a frame, with no artefacts that hide a small object
MASK_OPACITY = 110  # of 255: the object under a slot's mask stays visible
OUTLINE = rr.components.Radius.ui_points(1.5)  # thin at any zoom: the mask's edge, not a stroke over it


def pixel_boxes(masks: np.ndarray) -> np.ndarray:
    """(N, 4) pixel x1, y1, x2, y2 of non-empty (N, H, W) masks."""
    height, width = masks.shape[1:]
    valid = masks.reshape(len(masks), -1).any(1)
    return location_features(masks, valid, "bbox") * np.array(
        [width, height, width, height], dtype=np.float32
    )


def _label_map(masks: np.ndarray, indices) -> np.ndarray:
    """Masks ``indices`` as one map with mask ``j`` as class ``j + 1``; larger masks are drawn
    first so a small mask inside a large one stays visible."""
    labels = np.zeros(masks.shape[1:], dtype=np.int64)
    for j in sorted(indices, key=lambda j: -int(masks[j].sum())):
        labels[masks[j]] = j + 1
    return labels


def overlay_png(labels: np.ndarray, opacity: int = MASK_OPACITY):
    """A label map as a PNG overlay, class ``c`` in :func:`layout.palette` colour ``c - 1`` and
    class 0 transparent. A PNG of a mask is about a fifth of the same mask stored raw."""
    classes = np.unique(labels)
    classes = classes[classes > 0]
    table = np.zeros((int(labels.max(initial=0)) + 1, 4), dtype=np.uint8)
    for c in classes:
        red, green, blue = layout.palette(int(c) - 1)
        table[c] = (blue, green, red, opacity)  # OpenCV writes BGRA
    ok, png = cv2.imencode(".png", table[labels])
    if not ok:
        raise RuntimeError("OpenCV could not encode a PNG overlay")
    # Above the camera image (both would default to -10 and flicker), below label maps and boxes.
    return rr.EncodedImage(contents=png.tobytes(), media_type="image/png", draw_order=-5.0)


# The staging files of this process's recordings still being written: what a worker stopped
# between creating a recording and handing it to its owner removes on its way out.
OPEN_STAGING: set[Path] = set()


def remove_open_staging() -> None:
    for staging in list(OPEN_STAGING):
        staging.unlink(missing_ok=True)
        OPEN_STAGING.discard(staging)


FULL_BELOW = 1 << 20  # free bytes under which a disk counts as full for a recording's close


def _write_errno(folder: Path) -> int:
    """ENOSPC when ``folder``'s disk is (all but) full, EIO otherwise: what a failed write met."""
    try:
        return errno.ENOSPC if shutil.disk_usage(folder).free < FULL_BELOW else errno.EIO
    except OSError:
        return errno.EIO


def save_blueprint(folder: Path, kind: str, num_slots: int) -> Path:
    """Write a kind's layout beside its recordings (inside every recording it would cost more than
    the recording itself, about 5 KB a view). Written again with each recording, so a folder
    recorded into by a newer version gets that version's layout."""
    path = layout.blueprint_path(folder, kind, num_slots)
    with atomic_path(path) as staging:
        layout.default_blueprint(kind, num_slots).save(layout.application_id(kind, num_slots), staging)
    return path


def slot_tile(rgb: np.ndarray, mask: np.ndarray, size: int = layout.TILE_SIZE):
    """What the encoder saw of one slot (the frame with everything outside the mask black),
    cropped to the square around the mask with a margin and magnified to ``size`` pixels without
    smoothing; and the mask's outline in the tile's pixels."""
    ys, xs = np.nonzero(mask)
    side = int(max(ys.max() - ys.min(), xs.max() - xs.min()) * 1.25) + 4
    height, width = mask.shape
    side = min(side, height, width)
    top = int(np.clip((ys.max() + ys.min() - side) // 2, 0, height - side))
    left = int(np.clip((xs.max() + xs.min() - side) // 2, 0, width - side))
    window = (slice(top, top + side), slice(left, left + side))
    masked = rgb[window] * mask[window][..., None].astype(rgb.dtype)
    tile = cv2.resize(masked, (size, size), interpolation=cv2.INTER_NEAREST)
    outline = cv2.resize(mask[window].astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(outline, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    strips = [np.vstack([c[:, 0], c[:1, 0]]).astype(np.float32) + 0.5 for c in contours if len(c) > 1]
    return tile, strips


def cost_image(cost: np.ndarray, num_slots: int) -> np.ndarray:
    """The (slot x candidate) cost matrix as an RGB image, one pixel a cell, low cost bright; a
    first column in each slot's colour names the rows; cells never matched are dark grey."""
    finite = np.isfinite(cost)
    image = np.full((num_slots, cost.shape[1] + 1, 3), 40, dtype=np.uint8)
    image[:, 0] = [layout.palette(i) for i in range(num_slots)]
    if finite.any():
        low, high = cost[finite].min(), cost[finite].max()
        scaled = np.where(finite, (high - cost) / max(high - low, 1e-6), 0.0)
        colours = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
        image[: len(cost), 1:][finite] = colours[finite]
    return image


def _object_under(mask: np.ndarray, seg: np.ndarray) -> int:
    """The segmentation id under most of ``mask`` (0, the background, if nothing else)."""
    ids, counts = np.unique(seg[mask], return_counts=True)
    return int(ids[np.argmax(counts)]) if len(ids) else 0


def _segmentation(labels: np.ndarray):
    """A label map in the smallest integer type that holds it (uint8 halves the stored size)."""
    return rr.SegmentationImage(labels.astype(np.uint8 if labels.max(initial=0) < 256 else np.uint16))


class _Subtree:
    """A recording stream's logging below one entity path (see :meth:`Recording.tree`)."""

    def __init__(self, stream, root: str):
        self._stream, self._root = stream, root

    def log(self, path: str, *parts, **options) -> None:
        self._stream.log(f"{self._root}/{path}", *parts, **options)

    def set_time(self, *args, **options) -> None:
        self._stream.set_time(*args, **options)


class Recording:
    """An ``.rrd`` file of one ``kind`` (``collect``, ``segcheck``, ``rollout`` or ``replay``)
    written to a hidden name beside ``path`` and renamed there by :meth:`close`.

    ``objects`` maps segmentation ids to names; ``slot_objects`` (optional) the reference
    object id of every slot, for slot labels.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        objects: dict[int, str],
        num_slots: int,
        slot_objects=None,
        *,
        kind: str,
    ):
        self.kind = kind
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UsageError(
                f"cannot write recordings into {self.path.parent} ({e.strerror}): pass a writable folder"
            ) from None
        # A writer of this recording that was killed (SIGKILL, a worker's plain SIGTERM) left its
        # staging file; whoever writes the recording next removes it.
        remove_stale_staging(self.path.parent, self.path.name)
        self._staging = staging_path(self.path)
        OPEN_STAGING.add(self._staging)  # before the file exists: an interrupt may come at any point
        self.objects, self.num_slots = dict(objects), num_slots
        self.slot_objects = None if slot_objects is None else np.asarray(slot_objects)
        self._shown: set[str] = set()
        # Every chunk stores its schema (about 2 KB): batch an entity's rows into as few chunks as
        # memory allows rather than flushing on a timer (a slow segmenter would get one per frame).
        batching = rr.ChunkBatcherConfig(flush_tick=3600.0, flush_num_bytes=32 << 20, flush_num_rows=1 << 20)
        self.stream = rr.RecordingStream(
            layout.application_id(kind, num_slots), recording_id=str(uuid.uuid4()), batcher_config=batching
        )
        self.stream.save(self._staging)
        self._log_classes()

    def tree(self, root: str) -> "Recording":
        """This recording's entities again below ``root`` (``original/camera/rgb``, …), in the same
        file and on the same timelines: one of several rollouts shown side by side. The owner of
        the file closes it; a tree is never closed itself."""
        tree = copy.copy(self)  # not through __init__, which would open a second file
        tree.stream, tree._shown = _Subtree(self.stream, root), set()
        tree._log_classes()
        return tree

    def _log_classes(self) -> None:
        """The class names and colours of the segmentations and slots, once per file or tree."""
        # The background is transparent: a segmentation drawn over the camera tints the objects only.
        objects = [rr.AnnotationInfo(id=0, label="background", color=layout.TRANSPARENT)]
        objects += [
            rr.AnnotationInfo(id=int(i), label=name, color=layout.palette(int(i) - 1))
            for i, name in self.objects.items()
        ]
        self.stream.log(layout.GT_SEG, rr.AnnotationContext(objects), static=True)
        if self.num_slots == 0:
            return  # a demo has no slots, no binding: their classes would only cost space
        slot_classes = rr.AnnotationContext(
            [rr.AnnotationInfo(id=0, label="no slot", color=layout.TRANSPARENT)]
            + [
                rr.AnnotationInfo(id=i + 1, label=f"slot {i}", color=layout.palette(i))
                for i in range(self.num_slots)
            ]
        )
        for path in (layout.SLOTS, layout.PRED_SEG):
            self.stream.log(path, slot_classes, static=True)
        self.stream.log(
            layout.BINDING_ERRORS,
            rr.AnnotationContext([rr.AnnotationInfo(id=1, label="wrong", color=layout.ERROR_COLOR)]),
            static=True,
        )

    # ---------------------------------------------------------------------------- lifecycle
    def close(self) -> Path:
        try:
            try:
                self.stream.flush()
            except RuntimeError as error:  # rerun's file writer stopped (a full disk, a removed folder)
                raise OSError(
                    _write_errno(self.path.parent), f"rerun could not write it ({error})", str(self.path)
                ) from error
            self.stream.disconnect()
            # rerun's blueprint writer waits forever on a disk its file sink found full, deaf to
            # signals (rerun 0.2x); a full disk is told here instead.
            if _write_errno(self.path.parent) == errno.ENOSPC:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.path))
            save_blueprint(self.path.parent, self.kind, self.num_slots)
            os.replace(self._staging, self.path)
        except BaseException:  # a full disk, an interrupt: no staging file outlives the attempt
            self._staging.unlink(missing_ok=True)
            raise
        finally:
            OPEN_STAGING.discard(self._staging)
        return self.path

    def discard(self) -> None:
        self.stream.disconnect()
        self._staging.unlink(missing_ok=True)
        OPEN_STAGING.discard(self._staging)

    def __enter__(self):
        return self

    def __exit__(self, kind, error, traceback):
        if kind is None:
            self.close()
        else:
            self.discard()

    # ---------------------------------------------------------------------------- logging
    def _show(self, path: str, *parts) -> None:
        self.stream.log(path, *parts)
        self._shown.add(path)

    def _hide(self, path: str) -> None:
        """Clear what ``path`` shows from this step on. A path never shown is not logged at all:
        every entity costs its own chunk schemas (about 2 KB) in the file."""
        if path in self._shown:
            self.stream.log(path, rr.Clear(recursive=False))
            self._shown.discard(path)

    def object_name(self, object_id: int) -> str:
        return "background" if object_id == 0 else self.objects.get(object_id, f"object {object_id}")

    def slot_label(self, slot: int, reference: int, now: int) -> tuple[str, bool]:
        """``slot 1: distractor_cup`` when the slot holds its reference object; ``slot 1:
        reference distractor_cup, now banana ✗`` (wrong: True) when it holds another; ``slot 1:
        now banana`` when it has no reference."""
        if not reference:
            return f"slot {slot}: now {self.object_name(now)}", False
        if now == reference:
            return f"slot {slot}: {self.object_name(now)}", False
        return f"slot {slot}: reference {self.object_name(reference)}, now {self.object_name(now)} ✗", True

    def at(self, step: int, sim_time: float | None = None) -> None:
        self.stream.set_time("step", sequence=int(step))
        if sim_time is not None:
            self.stream.set_time("sim_time", duration=float(sim_time))

    def scalar(self, name: str, value: float) -> None:
        self.stream.log(layout.metric(name), rr.Scalars(float(value)))

    def event(self, text: str, level: str = "INFO") -> None:
        self.stream.log(layout.EVENTS, rr.TextLog(text, level=level))

    def camera(self, rgb: np.ndarray, seg: np.ndarray | None = None) -> None:
        self.stream.log(layout.RGB, rr.Image(rgb).compress(jpeg_quality=JPEG_QUALITY))
        if seg is None:
            return
        self.stream.log(layout.GT_SEG, _segmentation(seg))

    def slots(self, binding, errors: list[SlotError] = (), rgb=None, seg=None, slot_objects=None) -> None:
        """The bound slots' masks, boxes and label map, and the cost matrix that bound them.

        Each slot is labelled with its reference object (``slot_objects``, else the recording's)
        and the object it holds now: the one ``errors`` says it holds, else the object under most
        of its mask in ``seg``; a slot holding another object than its reference is marked ``✗``
        in red. With ``rgb``, each slot's tile shows its encoder input.
        """
        references = self.slot_objects if slot_objects is None else np.asarray(slot_objects)
        held = {e.slot: e.object_id for e in errors if e.slot >= 0}
        self.stream.log(layout.PRED_SEG, _segmentation(labels_from_masks(binding.masks)))
        boxes = pixel_boxes(binding.masks)
        marks = {}
        for i in range(len(binding.valid)):  # the pipeline may bind fewer slots than the layout shows
            if not binding.valid[i]:
                tile = layout.slot_input(i)
                for path in (
                    layout.slot_mask(i),
                    layout.slot_bbox(i),
                    tile,
                    f"{tile}/outline",
                    f"{tile}/label",
                ):
                    self._hide(path)
                continue
            reference = 0 if references is None or i >= len(references) else int(references[i])
            if i in held:
                now = held[i]
            else:
                now = reference if seg is None else _object_under(binding.masks[i], seg)
            label, wrong = self.slot_label(i, reference, now)
            marks[i] = wrong
            colour = layout.ERROR_COLOR if wrong else layout.palette(i)
            self._show(layout.slot_mask(i), overlay_png(binding.masks[i] * (i + 1)))
            self._show(
                layout.slot_bbox(i),
                rr.Boxes2D(
                    array=boxes[i : i + 1],
                    array_format=rr.Box2DFormat.XYXY,
                    class_ids=[i + 1],
                    colors=[colour],
                    labels=[label],
                    radii=1.0 if wrong else 0.5,
                ),
            )
            if rgb is not None:
                self._tile(i, rgb, binding.masks[i], label, wrong)
        self._cost(binding, marks)

    def _tile(self, slot: int, rgb: np.ndarray, mask: np.ndarray, label: str, wrong: bool) -> None:
        tile, outline = slot_tile(rgb, mask)
        path = layout.slot_input(slot)
        self._show(path, rr.Image(tile).compress(jpeg_quality=JPEG_QUALITY))
        self._show(f"{path}/outline", rr.LineStrips2D(outline, colors=[layout.palette(slot)], radii=OUTLINE))
        self._show(
            f"{path}/label",
            rr.Boxes2D(
                array=[[0, 0, layout.TILE_SIZE, layout.TILE_SIZE]],
                array_format=rr.Box2DFormat.XYXY,
                colors=[layout.ERROR_COLOR if wrong else layout.palette(slot)],
                labels=[label],
                radii=rr.components.Radius.ui_points(3.0 if wrong else 1.5),
            ),
        )

    def _cost(self, binding, marks: dict[int, bool]) -> None:
        """The cost matrix as numbers (``binding/cost``) and as an image with the chosen cell of
        every bound slot boxed and labelled with its cost, red for a wrongly bound slot."""
        cost = np.where(np.isfinite(binding.cost), binding.cost, np.nan).astype(np.float32)
        if not cost.size:
            for path in (layout.COST, layout.COST_MAP, layout.ASSIGNMENT):
                self._hide(path)
            return
        self._show(layout.COST, rr.Tensor(cost, dim_names=["slot", "candidate"]))
        self._show(layout.COST_MAP, rr.Image(cost_image(binding.cost, len(binding.valid))))
        chosen = [(i, int(j)) for i, j in enumerate(binding.assignment) if j >= 0 and i in marks]
        if chosen:
            self._show(
                layout.ASSIGNMENT,
                rr.Boxes2D(
                    array=[[j + 1, i, 1, 1] for i, j in chosen],
                    array_format=rr.Box2DFormat.XYWH,
                    colors=[layout.ERROR_COLOR if marks[i] else (255, 255, 255) for i, _ in chosen],
                    labels=[f"{round(float(cost[i, j]), 2) + 0.0:.2f}" for i, j in chosen],  # no "-0.00"
                    radii=0.05,
                ),
            )
        else:
            self._hide(layout.ASSIGNMENT)

    def where(self, frame) -> None:
        """What the where pipeline proposed and dropped in one frame (a ``FrameSlots``)."""
        proposals = frame.proposals
        for path, indices in (
            (layout.PROPOSALS, range(len(proposals))),
            (layout.SCREENED_OUT, frame.screened_out),
            (layout.SUPPRESSED, frame.suppressed),
        ):
            if len(indices):
                self._show(path, overlay_png(_label_map(proposals, indices)))
            else:
                self._hide(path)
        if frame.background is not None:
            self._show(layout.BACKGROUND, overlay_png(frame.background.astype(np.int64)))

    def binding_errors(self, seg: np.ndarray, errors: list[SlotError]) -> None:
        """Red boxes on the objects missed or wrongly bound in this frame (cleared when none)."""
        self.scalar("binding_errors", len(errors))
        if not errors:
            self._hide(layout.BINDING_ERRORS)
            return
        texts = [describe_error(e, self.objects) for e in errors]
        boxes = pixel_boxes(gt_masks(seg, [e.object_id for e in errors]))
        self._show(
            layout.BINDING_ERRORS,
            rr.Boxes2D(
                array=boxes, array_format=rr.Box2DFormat.XYXY, class_ids=[1] * len(errors), labels=texts
            ),
        )
        for error, text in zip(errors, texts):
            self.event(text, "ERROR" if error.kind == SEGMENTATION_MISS else "WARN")

    def end_effector(self, position, path=None) -> None:
        self.stream.log(
            layout.EE, rr.Points3D([position], radii=0.012, colors=[(240, 240, 240)], labels=["end effector"])
        )
        if path is not None and len(path) > 1:
            self.stream.log(
                layout.EE_PATH,
                rr.LineStrips3D([np.asarray(path)[:, :3]], radii=0.003, colors=[(200, 200, 200)]),
            )

    def object_poses(self, poses: dict[str, np.ndarray]) -> None:
        """``poses`` maps an object name to its pose: xyz and quaternion xyzw (7 numbers)."""
        for name, pose in poses.items():
            pose = np.asarray(pose, dtype=np.float32)
            self.stream.log(
                layout.object_entity(name),
                rr.Transform3D(translation=pose[:3], quaternion=rr.Quaternion(xyzw=pose[3:7])),
                rr.TransformAxes3D(0.05),
            )

    def action(self, action, ee_position=None, expert: bool = False) -> None:
        """An 8-vector keyframe action (xyz, quaternion xyzw, gripper open) as a target point,
        with an arrow from the end effector when its position is known."""
        action = np.asarray(action, dtype=np.float32)
        path = layout.EXPERT_ACTION if expert else layout.ACTION
        color = (60, 200, 90) if expert else (255, 170, 0)
        label = f"{'expert' if expert else 'action'}: gripper {'open' if action[7] >= 0.5 else 'closed'}"
        parts = [rr.Points3D([action[:3]], radii=0.01, colors=[color], labels=[label])]
        if ee_position is not None:
            parts.append(
                rr.Arrows3D(
                    origins=[ee_position],
                    vectors=[action[:3] - np.asarray(ee_position, dtype=np.float32)],
                    colors=[color],
                )
            )
        self.stream.log(path, *parts)
