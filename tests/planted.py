"""Planted slot bindings for the attribution and recording tests."""

import numpy as np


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
    import json

    from pocr_bench.demos.reader import read_demos
    from pocr_bench.learn.attribution import reference_slot_objects, task_relevant_objects
    from pocr_bench.learn.representations import SlotConfig, SlotRepresentation
    from pocr_bench.viz.recorders import RolloutRecorder
    from pocr_bench.where.metrics import slot_errors
    from pocr_bench.where.pipeline import WhereConfig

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
