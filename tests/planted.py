"""Planted slot bindings, policies and segmenter faults for the attribution, replay and recording
tests."""

import json

import numpy as np
import torch

from pocr_bench.bench.explain import record_failure, replay_failures
from pocr_bench.bench.methods import get_method
from pocr_bench.demos.dataset import collect
from pocr_bench.demos.expert import resolve_waypoint
from pocr_bench.demos.reader import read_demos
from pocr_bench.learn.attribution import reference_slot_objects, task_relevant_objects
from pocr_bench.learn.evaluate import SlotTruth, evaluate, evaluation_seeds
from pocr_bench.learn.observers import SlotObserver
from pocr_bench.learn.representations import SlotConfig, SlotRepresentation
from pocr_bench.learn.train import encode_actions
from pocr_bench.sim.env import KeyframeEnv
from pocr_bench.viz.recorders import RolloutRecorder
from pocr_bench.where.gt import GroundTruthSegmenter
from pocr_bench.where.metrics import slot_errors
from pocr_bench.where.pipeline import WhereConfig


def slot_masks_for(seg: np.ndarray, order, num_slots: int) -> np.ndarray:
    """(num_slots, H, W) masks: slot ``i`` holds object ``order[i]`` exactly (0 or past the end: empty)."""
    masks = np.zeros((num_slots,) + seg.shape, bool)
    for slot, obj in enumerate(order):
        if obj:
            masks[slot] = seg == obj
    return masks


def replay_rollout(data, where: str, path, demo_index: int = 0, num_slots: int | None = None):
    """A rollout recording as the rollout loop writes one: a stored demo's frames replayed through
    ``where``'s slot pipeline, every step's errors classified for the task-relevant objects, the
    demo's actions as the policy's and the expert's. Returns the written path and the demo."""
    attrs, demos = read_demos(data)
    objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
    config = WhereConfig(where) if num_slots is None else WhereConfig(where, num_slots=num_slots)
    pipeline = SlotRepresentation.from_demos(data, SlotConfig(config)).pipeline
    slot_objects = reference_slot_objects(
        pipeline.reference_masks, pipeline.reference_seg, pipeline.num_slots
    )
    relevant = [i for i, name in objects.items() if name in task_relevant_objects(attrs["task"])]
    recorder = RolloutRecorder(path, objects, pipeline.num_slots, slot_objects)
    demo = demos[demo_index]
    pipeline.new_episode()
    for step, (rgb, seg, proprio, action) in enumerate(zip(demo.rgb, demo.seg, demo.proprio, demo.actions)):
        frame = pipeline(rgb, seg)
        errors = slot_errors(seg, frame.binding.masks, slot_objects, relevant)
        obs = {"rgb": rgb, "seg": seg, "proprio": proprio}
        recorder.log_step(step, 0.5 * step, obs, frame, action, action, errors=errors)
    return recorder.finish(True), demo


class ReadsTheBoxSlot(torch.nn.Module):
    """A stand-in for a trained slot policy, through the same interface: the expert's keyframe for
    the step while the box's slot holds a mask, and 30 cm above it when the slot is empty."""

    recurrent = False

    def __init__(self, env, slot: int):
        super().__init__()
        self.env, self.slot = env, slot
        self.register_buffer("device_marker", torch.zeros(1))

    def act(self, inputs, state=None):
        step = state or 0
        action = resolve_waypoint(self.env, self.env.task.expert[min(step, len(self.env.task.expert) - 1)])
        if inputs["slots"][0, self.slot, -1] < 0.5:  # the box is in no slot: the policy is lost
            action = action.copy()
            action[2] += 0.3
        return torch.from_numpy(encode_actions(action[None].astype(np.float64))), step + 1


class DropsTheBox:
    """The ground-truth segmenter, except that the box is missing from every frame after the
    first of an episode (``reset`` starts the next)."""

    def __init__(self, robot: int, box: int):
        self.truth, self.box, self.frames = GroundTruthSegmenter(robot), box, 0

    def reset(self):
        self.frames = 0

    def propose(self, rgb, seg):
        self.frames += 1
        return self.truth.propose(rgb, np.where(seg == self.box, 0, seg) if self.frames > 1 else seg)


def close_box_observer(folder):
    """A GT-mask slot observer of close_box (2 demos at 64²), its env, and the box's id and slot."""
    collect("close_box", 2, seed=0, out_dir=folder, image_size=64, progress=False)
    representation = SlotRepresentation.from_demos(
        folder / "close_box.h5", SlotConfig(WhereConfig("gt"), what="none")
    )
    observer = SlotObserver(get_method("pocr/gt-none"), representation)
    env = KeyframeEnv("close_box", image_size=64)
    box = next(i for i, name in env.objects.items() if name == "box")
    slot = int(np.nonzero(SlotTruth.of(env, observer).slot_objects == box)[0][0])
    return observer, env, box, slot


def planted_replay_recording(observer, env, box: int, slot: int, path):
    """The planted fault's failed rollout explained (``DropsTheBox`` as the segmenter, each
    episode starting with a fresh count) and recorded with its replays. Returns the failure and
    the recording's path; the observer's segmenter and the env are left as they were."""
    policy = ReadsTheBoxSlot(env, slot)
    robot = next(i for i, name in env.objects.items() if name == "robot")
    pipeline = observer.representation.pipeline
    honest, pipeline.segmenter = pipeline.segmenter, DropsTheBox(robot, box)
    reset = env.reset

    def reset_counting(*args, **kwargs):
        pipeline.segmenter.reset()
        return reset(*args, **kwargs)

    env.reset = reset_counting
    try:
        seeds = evaluation_seeds(1)
        (failure,) = replay_failures(env, policy, observer, seeds, evaluate([env], policy, observer, seeds))
        return failure, record_failure(env, policy, observer, failure, path)
    finally:
        pipeline.segmenter = honest
        del env.reset
