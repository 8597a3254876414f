"""The four recordings: a collected demo, a segmenter check of a demo, a policy rollout, and a
failed rollout with its counterfactual replays."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import rerun as rr

from ..io import remove_stale_staging, staging_path
from ..learn.attribution import Attribution
from . import layout
from .recording import Recording

# The staging folder of a collection's recordings (``.collect.tmp-<pid>`` inside their folder).
STAGING_NAME = "collect"


class DemoRecorder:
    """``collect``'s per-demo hook: writes ``<out_dir>/<task>-<demo>.rrd`` from the arrays stored
    for the demo (see :func:`pocr_bench.demos.dataset.episode_arrays`).

    The recordings of one collection are written into a staging folder beside ``out_dir`` and
    moved into place together by :meth:`publish`, once the demo file is written, as the demo
    file itself is: an interrupted collection leaves the previous complete set where it was."""

    def __init__(self, out_dir: str | os.PathLike):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(self.out_dir, STAGING_NAME)  # left by a collection that was killed
        self.staging = staging_path(self.out_dir / STAGING_NAME)
        self.written: list[Path] = []  # where each recording will be once published

    def publish(self) -> list[Path]:
        """Move this collection's recordings (and their layout) into ``out_dir``."""
        if self.staging.is_dir():
            for staged in sorted(self.staging.iterdir()):
                os.replace(staged, self.out_dir / staged.name)
            self.staging.rmdir()
        return self.written

    def discard(self) -> None:
        """Drop this collection's recordings (its demo file was not written)."""
        shutil.rmtree(self.staging, ignore_errors=True)

    def __call__(self, env, demo: str, arrays: dict[str, np.ndarray]) -> Path:
        frames = arrays["frame_index"]
        ee = arrays["dense/ee_pose"][:, :3]
        keyframes = arrays["keyframes"]
        with Recording(
            self.staging / f"{env.task.name}-{demo}.rrd", env.objects, num_slots=0, kind="collect"
        ) as recording:
            stream = recording.stream
            stream.log(
                layout.KEYFRAMES,
                rr.Points3D(
                    ee[keyframes],
                    radii=0.008,
                    colors=[(120, 160, 255)],
                    labels=[f"keyframe {k}" for k in range(len(keyframes))],
                ),
                static=True,
            )
            stream.log(
                layout.EE_PATH, rr.LineStrips3D([ee], radii=0.003, colors=[(200, 200, 200)]), static=True
            )
            for step, frame in enumerate(frames):
                recording.at(step, arrays["dense/sim_time"][frame])
                recording.camera(arrays["obs/rgb"][step], arrays["obs/seg"][step])
                recording.end_effector(ee[frame])
                poses = arrays["dense/object_poses"][frame]
                recording.object_poses(dict(zip(env.task.object_names, poses)))
                recording.action(arrays["actions"][step], ee[frame], expert=False)
                recording.scalar("gripper_open", arrays["dense/gripper_open"][frame])
                if arrays["is_keyframe"][step]:
                    recording.event(
                        f"keyframe {int(np.searchsorted(keyframes, frame))} reached (dense frame {frame})"
                    )
        self.written.append(self.out_dir / recording.path.name)
        return self.written[-1]


class SegcheckRecorder:
    """``segcheck``'s per-frame hook: the whole check as one ``<out_dir>/<task>-<where>.rrd``.

    ``step`` counts frames across the check's demos (a file per demo would spend more on its
    per-entity overhead than on its frames); an event marks where each demo starts. Use as a
    context manager: the file is renamed into place on leaving it, or removed if an error escapes.
    """

    def __init__(self, out_dir: str | os.PathLike, task: str, where: str, objects: dict[int, str]):
        self.path, self.objects = Path(out_dir) / f"{task}-{where}.rrd", objects
        self.recording: Recording | None = None  # opened at the first frame, sized by the pipeline's slots
        self.demo: str | None = None
        self.step = 0
        self.written: list[Path] = []

    def __call__(
        self,
        demo: str,
        index: int,
        rgb,
        seg,
        frame,
        ari: float,
        errors: list,
        visible: int,
        slot_objects=None,
    ) -> None:
        """One frame; ``slot_objects``: each slot's reference object id, as the demo's first
        frame assigned them (for the slot labels)."""
        if self.recording is None:
            self.recording = Recording(self.path, self.objects, len(frame.binding.valid), kind="segcheck")
        recording = self.recording
        recording.at(self.step)
        if demo != self.demo:
            recording.event(f"{demo} starts (its frame 0 assigns objects to slots)")
            self.demo = demo
        recording.camera(rgb, seg)
        recording.where(frame)
        recording.slots(frame.binding, errors, rgb, seg, slot_objects)
        recording.binding_errors(seg, errors)
        recording.scalar("fg_ari", ari)
        recording.scalar("binding_accuracy", (visible - len(errors)) / visible if visible else 1.0)
        self.step += 1

    def __enter__(self):
        return self

    def __exit__(self, kind, error, traceback):
        if self.recording is None:
            return
        if kind is None:
            self.written.append(self.recording.close())
        else:
            self.recording.discard()


class RolloutRecorder:
    """One policy rollout as ``path`` (an ``.rrd``), written when :meth:`finish` is called.

    ::

        recorder = RolloutRecorder(path, objects=env.objects, num_slots=k, slot_objects=slot_objects)
        for step in range(max_keyframes):
            recorder.log_step(step, env.sim_steps / env.backend.sim_hz, obs, frame_slots,
                              predicted_action, expert_action=None, object_poses=None, errors=errors)
            obs, ... = env.step(predicted_action)
        recorder.finish(success, attribution)     # -> the written path

    - ``objects``: segmentation id -> object name (``env.objects``).
    - ``slot_objects``: each slot's reference object id
      (:func:`pocr_bench.learn.attribution.reference_slot_objects`), for the slot labels.
    - ``errors``: the step's :func:`~pocr_bench.where.metrics.slot_errors` of the task-relevant
      objects, as the rollout loop classified them (it classifies each step once, for the
      recording and the attribution alike); missed and wrongly bound objects are marked.
    - ``obs``: the observation the policy acted on (``rgb``, ``seg``, ``proprio``).
    - ``frame_slots``: the where pipeline's ``FrameSlots`` for that observation (None for flat
      representations).
    - ``predicted_action`` / ``expert_action``: 8-vector keyframe actions (xyz, quaternion xyzw,
      gripper open); the expert's where one exists for the same state.
    - ``object_poses``: optional name -> 7-vector pose (xyz, quaternion xyzw).
    - ``finish(success, attribution)``: logs the outcome and, for a failed rollout, the
      :class:`~pocr_bench.learn.attribution.Attribution` at the step it first went wrong; then the
      file is renamed into place. :meth:`discard` drops an unfinished recording.
    """

    def __init__(
        self, path: str | os.PathLike, objects: dict[int, str], num_slots: int = 10, slot_objects=None
    ):
        self._start(Recording(path, objects, num_slots, slot_objects, kind="rollout"), owner=True)

    @classmethod
    def tree_of(cls, recording: Recording, root: str, first_step: int = 0) -> "RolloutRecorder":
        """A rollout logged below ``root`` in ``recording``, whose owner closes it, from step
        ``first_step`` on (the steps before are another tree's)."""
        recorder = cls.__new__(cls)
        recorder._start(recording.tree(root), owner=False, first_step=first_step)
        return recorder

    def _start(self, recording: Recording, owner: bool, first_step: int = 0) -> None:
        self.recording, self.owner, self.first_step = recording, owner, first_step
        self.ee_path: list[np.ndarray] = []
        self.sim_times: dict[int, float] = {}  # so the outcome and first error sit right on both timelines
        self.last_step = 0

    def log_step(
        self,
        step: int,
        sim_time: float,
        obs: dict,
        frame_slots=None,
        predicted_action=None,
        expert_action=None,
        object_poses=None,
        errors=None,
    ) -> None:
        recording = self.recording
        self.last_step = step
        self.sim_times[step] = sim_time
        ee = np.asarray(obs["proprio"][:3], dtype=np.float32)
        self.ee_path.append(ee)
        if step < self.first_step:
            return  # shown by the tree this one branches from; its path is drawn from here on
        recording.at(step, sim_time)
        seg = obs.get("seg")
        recording.camera(obs["rgb"], seg)
        recording.end_effector(ee, np.stack(self.ee_path))
        if object_poses:
            recording.object_poses(object_poses)
        if frame_slots is not None:
            if errors is not None and seg is not None:
                recording.binding_errors(seg, errors)
            recording.where(frame_slots)
            recording.slots(frame_slots.binding, errors or [], obs["rgb"], seg)
        if predicted_action is not None:
            recording.action(predicted_action, ee)
            recording.scalar("gripper_open", predicted_action[7])
        if expert_action is not None:
            recording.action(expert_action, ee, expert=True)
            if predicted_action is not None:
                recording.scalar(
                    "action_error_m",
                    np.linalg.norm(np.asarray(predicted_action[:3]) - np.asarray(expert_action[:3])),
                )

    def finish(self, success: bool, attribution: Attribution | None = None) -> Path:
        recording = self.recording
        recording.at(self.last_step, self.sim_times.get(self.last_step))
        recording.scalar("success", float(success))
        recording.event("success" if success else "failure", "INFO" if success else "WARN")
        if attribution is not None:
            step = self.last_step if attribution.step is None else attribution.step
            recording.at(step, self.sim_times.get(step))
            where = "step unknown" if attribution.step is None else f"first at step {attribution.step}"
            recording.stream.log(
                layout.FIRST_ERROR,
                rr.TextLog(f"{attribution.kind} ({where}): {attribution.detail}", level="ERROR"),
            )
        return recording.close() if self.owner else recording.path

    def mark(self, step: int, text: str, level: str = "INFO") -> None:
        """An event at ``step`` of this rollout, on both timelines."""
        self.recording.at(step, self.sim_times.get(step))
        self.recording.event(text, level)

    def discard(self) -> None:
        if self.owner:
            self.recording.discard()


def rollout_recorders(folder: Path, episodes: int):
    """:func:`~pocr_bench.learn.evaluate.evaluate`'s ``recorders``: the rollouts of the first
    ``episodes`` seeds as ``<folder>/<task>-seed<seed>.rrd``."""

    def recorder_for(env, index: int, seed: int, truth) -> RolloutRecorder | None:
        if index >= episodes:
            return None
        path = Path(folder) / f"{env.task.name}-seed{seed}.rrd"
        if truth is None:
            return RolloutRecorder(path, env.objects, 0)
        return RolloutRecorder(path, env.objects, truth.num_slots, truth.slot_objects)

    return recorder_for


class ReplayRecorder:
    """A failed rollout and its counterfactual replays (:mod:`pocr_bench.learn.replay`) as one
    ``path`` (an ``.rrd``): the original below ``original/``, each replay below its swap's name
    (``gt_masks/…``) from the step it branches at, all on the same timelines, each tree laid out
    as a rollout recording. Where a replay's actions part from the original's is marked in its
    tree's events and in the ``replays`` log beside the trees.

    ::

        with ReplayRecorder(path, env.objects, num_slots, slot_objects) as recording:
            original = evaluate([env], policy, observer, [seed], recorder=recording.original())
            branch = recording.branch("gt_masks", start)
            replayed = evaluate(..., intervention=..., recorder=branch)
            recording.parting(branch, "gt_masks", start, parted_at, replayed.successes[0])
    """

    def __init__(self, path: str | os.PathLike, objects: dict[int, str], num_slots: int, slot_objects=None):
        self.recording = Recording(path, objects, num_slots, slot_objects, kind="replay")

    def original(self) -> RolloutRecorder:
        return RolloutRecorder.tree_of(self.recording, layout.ORIGINAL)

    def branch(self, swap: str, start: int) -> RolloutRecorder:
        if swap not in layout.replay_trees(self.recording.num_slots):
            raise ValueError(f"a recording of {self.recording.num_slots} slots has no {swap!r} replay")
        return RolloutRecorder.tree_of(self.recording, swap, first_step=start)

    def parting(
        self, branch: RolloutRecorder, swap: str, start: int, step: int | None, success: bool
    ) -> None:
        """Mark the step where ``branch``'s actions first differ from the original's (None: they
        never do), and how the replay ends."""
        outcome = "succeeds" if success else "fails"
        if step is None:
            text = f"{swap} from step {start}: acts as the original throughout, and {outcome}"
            step = start
        else:
            text = f"{swap} from step {start}: parts from the original at step {step}, and {outcome}"
        level = "INFO" if success else "WARN"
        branch.mark(step, text, level)
        self.recording.stream.log(layout.REPLAYS, rr.TextLog(text, level=level))

    def __enter__(self):
        return self

    def __exit__(self, kind, error, traceback):
        if kind is None:
            self.recording.close()
        else:
            self.recording.discard()
