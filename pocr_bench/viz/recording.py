"""One episode's ``.rrd`` file: the shared logging of cameras, slots, robot, objects and actions."""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np
import rerun as rr

from ..errors import UsageError
from ..io import atomic_path, staging_path
from ..learn.attribution import describe_error
from ..where.binding import location_features
from ..where.metrics import SEGMENTATION_MISS, SlotError, gt_masks, labels_from_masks
from . import layout

JPEG_QUALITY = 80  # at 128² about 2 KB a frame, with no artefacts that hide a small object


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


def overlay_png(labels: np.ndarray, opacity: int = 150):
    """A label map as a PNG overlay, class ``c`` in :func:`layout.palette` colour ``c - 1`` and
    class 0 transparent. A PNG of a mask is about a fifth of the same mask stored raw."""
    import cv2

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


def save_blueprint(folder: Path, num_slots: int) -> Path:
    """Write the default layout once per folder: inside every recording it would cost more than
    the recording itself (about 5 KB a view)."""
    path = layout.blueprint_path(folder, num_slots)
    if not path.is_file():
        with atomic_path(path) as staging:
            layout.default_blueprint(num_slots).save(layout.APPLICATION_ID, staging)
    return path


def _segmentation(labels: np.ndarray):
    """A label map in the smallest integer type that holds it (uint8 halves the stored size)."""
    return rr.SegmentationImage(labels.astype(np.uint8 if labels.max(initial=0) < 256 else np.uint16))


class Recording:
    """An ``.rrd`` file written to a hidden name beside ``path`` and renamed there by :meth:`close`.

    ``objects`` maps segmentation ids to names; ``slot_objects`` (optional) the reference
    object id of every slot, for slot labels.
    """

    def __init__(self, path: str | os.PathLike, objects: dict[int, str], num_slots: int, slot_objects=None):
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise UsageError(
                f"cannot write recordings into {self.path.parent} ({e.strerror}): pass a writable folder"
            ) from None
        self._staging = staging_path(self.path)
        self.objects, self.num_slots = dict(objects), num_slots
        self.slot_objects = None if slot_objects is None else np.asarray(slot_objects)
        self._shown: set[str] = set()
        # Every chunk stores its schema (about 2 KB): batch an entity's rows into as few chunks as
        # memory allows rather than flushing on a timer (a slow segmenter would get one per frame).
        batching = rr.ChunkBatcherConfig(flush_tick=3600.0, flush_num_bytes=32 << 20, flush_num_rows=1 << 20)
        self.stream = rr.RecordingStream(
            layout.APPLICATION_ID, recording_id=str(uuid.uuid4()), batcher_config=batching
        )
        self.stream.save(self._staging)
        objects = [rr.AnnotationInfo(id=0, label="background", color=(0, 0, 0))]
        objects += [
            rr.AnnotationInfo(id=int(i), label=name, color=layout.palette(int(i) - 1))
            for i, name in self.objects.items()
        ]
        self.stream.log(layout.GT_SEG, rr.AnnotationContext(objects), static=True)
        slot_classes = rr.AnnotationContext(
            [
                rr.AnnotationInfo(id=i + 1, label=self.slot_name(i), color=layout.palette(i))
                for i in range(num_slots)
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
        self.stream.flush()
        self.stream.disconnect()
        save_blueprint(self.path.parent, self.num_slots)
        os.replace(self._staging, self.path)
        return self.path

    def discard(self) -> None:
        self.stream.disconnect()
        self._staging.unlink(missing_ok=True)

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

    def slot_name(self, slot: int) -> str:
        owner = None if self.slot_objects is None else int(self.slot_objects[slot])
        return f"slot {slot}" + (f" ({self.objects.get(owner, owner)})" if owner else "")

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

    def slots(self, binding, errors: list[SlotError] = ()) -> None:
        """The bound slots' masks, boxes and label map, and the cost matrix that bound them; a
        slot holding an object of another slot (in ``errors``) is labelled so."""
        wrong_slots = {e.slot: self.objects.get(e.object_id, str(e.object_id)) for e in errors if e.slot >= 0}
        self.stream.log(layout.PRED_SEG, _segmentation(labels_from_masks(binding.masks)))
        boxes = pixel_boxes(binding.masks)
        for i in range(len(binding.valid)):  # the pipeline may bind fewer slots than the layout shows
            if not binding.valid[i]:
                self._hide(layout.slot_mask(i))
                self._hide(layout.slot_bbox(i))
                continue
            label = self.slot_name(i) + (f" ✗ holds {wrong_slots[i]}" if i in wrong_slots else "")
            self._show(layout.slot_mask(i), overlay_png(binding.masks[i] * (i + 1)))
            self._show(
                layout.slot_bbox(i),
                rr.Boxes2D(
                    array=boxes[i : i + 1],
                    array_format=rr.Box2DFormat.XYXY,
                    class_ids=[i + 1],
                    labels=[label],
                ),
            )
        cost = np.where(np.isfinite(binding.cost), binding.cost, np.nan).astype(np.float32)
        if cost.size:
            self._show(layout.COST, rr.Tensor(cost, dim_names=["slot", "candidate"]))
        else:
            self._hide(layout.COST)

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
