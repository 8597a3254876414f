"""The recorders' rerun recordings read back: frame counts, stable slot colours, marked errors,
and the recordings' size."""

import json
import os
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from pocr_bench import cli
from pocr_bench.bench.segcheck import run_segcheck
from pocr_bench.demos import dataset
from pocr_bench.demos.reader import read_demos
from pocr_bench.learn.attribution import (
    BINDING_ERROR,
    POLICY_ERROR,
    attribute_failure,
    reference_slot_objects,
    task_relevant_objects,
)
from pocr_bench.learn.representations import SlotConfig, SlotRepresentation
from pocr_bench.where.binding import Binding
from pocr_bench.where.metrics import reference_assignment, slot_errors, slot_objects_of, visible_objects
from pocr_bench.where.pipeline import FrameSlots, WhereConfig

from ..planted import slot_masks_for

pytest.importorskip("rerun", reason="rerun-sdk is not installed")
from pocr_bench.viz import layout  # noqa: E402
from pocr_bench.viz.recorders import RolloutRecorder, SegcheckRecorder  # noqa: E402

from .recordings import assert_no_staging_files, decode_png, read_entities, timed  # noqa: E402

# At 128². The faithful pick_up_cup's frames (two cups anywhere in a turned 0.4 × 0.6 m area,
# any of 19 distractor colours) measured 1.08 MB per 100 frames over this module's two demos:
# their busier images compress less than the earlier task's, which stayed under 1 MB.
MAX_BYTES_PER_100_FRAMES = 1_250_000


def test_an_interrupted_recollection_leaves_the_previous_recordings_in_place(
    collected, tmp_path, monkeypatch
):
    """Collecting again into a folder of complete recordings and stopping halfway loses none of
    them: the new set is written beside the old and moved in only with its demo file."""
    folder = tmp_path / "rerun"
    shutil.copytree(collected / "rerun", folder)
    shutil.copytree(collected / "demos", tmp_path / "demos")
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    real, calls = dataset.run_expert_episode, []

    def stopped_during_the_second_demo(env, seed):
        calls.append(seed)
        if len(calls) == 2:  # demo 0 is recorded by now
            raise KeyboardInterrupt
        return real(env, seed)

    monkeypatch.setattr(dataset, "run_expert_episode", stopped_during_the_second_demo)
    arguments = ["collect", "--task", "pick_up_cup", "--num-demos", "2", "--seed", "3", "--image-size", "128"]
    arguments += ["--out", str(tmp_path / "demos"), "--rerun", str(folder), "--no-progress"]
    assert cli.main(arguments) == 130 and len(calls) == 2
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before
    assert_no_staging_files(folder)
    # A collection killed outright (no clean-up) leaves its staging folder; the next one removes it.
    dead = folder / ".collect.tmp-999999999"
    dead.mkdir()
    (dead / "pick_up_cup-demo_0.rrd").write_bytes(b"half")
    monkeypatch.setattr(dataset, "run_expert_episode", real)
    assert cli.main(arguments) == 0
    assert_no_staging_files(folder)
    assert sorted(p.name for p in folder.glob("*.rrd")) == [
        "pick_up_cup-demo_0.rrd",
        "pick_up_cup-demo_1.rrd",
    ]


def test_collect_records_every_demo_with_the_documented_layout(collected):
    folder = collected / "rerun"
    with h5py.File(collected / "demos" / "pick_up_cup.h5") as f:
        frames = {name: len(f["data"][name]["actions"]) for name in f["data"]}
        keyframe_counts = {name: int(f["data"][name]["is_keyframe"][()].sum()) for name in f["data"]}
        objects = json.loads(f["data"].attrs["objects"])
    assert sorted(p.name for p in folder.glob("*.rrd")) == [
        "pick_up_cup-demo_0.rrd",
        "pick_up_cup-demo_1.rrd",
    ]
    assert layout.blueprint_path(folder, "collect", 0).is_file()
    assert_no_staging_files(folder)
    for demo, count in frames.items():
        entities = read_entities(folder / f"pick_up_cup-{demo}.rrd")
        expected = {
            "camera/rgb",
            "camera/gt_seg",
            "robot/ee",
            "robot/ee/path",
            "robot/keyframes",
            "objects/target_cup",
            "objects/distractor_cup",
            "policy/action",
            "metrics/gripper_open",
            "events",
        }
        assert expected <= set(entities)
        for entity in ("camera/rgb", "camera/gt_seg", "robot/ee", "objects/target_cup", "policy/action"):
            assert len(timed(entities[entity], "log_time")) == count, entity
        assert sorted(timed(entities["camera/rgb"], "log_time")) == list(range(count))
        assert all(row["EncodedImage:media_type"] == ["image/jpeg"] for row in entities["camera/rgb"])
        context = next(
            row["AnnotationContext:context"]
            for row in entities["camera/gt_seg"]
            if row.get("AnnotationContext:context")
        )
        labels = {c["class_id"]: c["class_description"]["info"]["label"] for c in context[0]}
        assert {int(k): v for k, v in objects.items()}.items() <= labels.items()
        sim_times = [row["sim_time"] for row in entities["camera/rgb"]]
        assert sim_times == sorted(sim_times) and sim_times[-1] > sim_times[0]
        keyframe_events = [
            t for t in timed(entities["events"], "TextLog:text").values() if "keyframe" in t[0]
        ]
        assert len(keyframe_events) == keyframe_counts[demo]


def test_recordings_fit_the_size_budget(collected, tmp_path):
    demos = collected / "demos" / "pick_up_cup.h5"
    recordings = sorted((collected / "rerun").glob("*.rrd"))
    with h5py.File(demos) as f:
        frames = sum(len(f["data"][name]["actions"]) for name in f["data"])
    assert sum(p.stat().st_size for p in recordings) / frames * 100 <= MAX_BYTES_PER_100_FRAMES
    attrs, _ = read_demos(demos, 1)
    objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
    sizes = {}
    for max_demos in (1, 2):
        with SegcheckRecorder(tmp_path / str(max_demos), "pick_up_cup", "gt", objects) as recorder:
            report = run_segcheck(demos, "gt", max_demos, recorder=recorder)
        sizes[report["frames"]] = recorder.written[0].stat().st_size
    # A check is one file: a fixed cost (its entities' schemas and index) and a cost per frame.
    (few, small), (many, large) = sorted(sizes.items())
    per_frame = (large - small) / (many - few)
    assert small + (100 - few) * per_frame <= MAX_BYTES_PER_100_FRAMES


@pytest.fixture(scope="module")
def gt_segcheck(collected, tmp_path_factory):
    """`segcheck --where gt --rerun` on the collected demos, into a folder where a segcheck killed
    before it finished (no clean-up ran) left its staging file: the folder, the report and the
    recording's entities."""
    folder = tmp_path_factory.mktemp("segcheck")
    (folder / ".pick_up_cup-gt.rrd.tmp-999999999").write_bytes(b"half a recording")
    command = [
        sys.executable,
        "-m",
        "pocr_bench.cli",
        "segcheck",
        "--data",
        str(collected / "demos" / "pick_up_cup.h5"),
    ]
    command += ["--where", "gt", "--rerun", str(folder), "--report-json", str(folder / "report.json")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    return (
        folder,
        json.loads((folder / "report.json").read_text()),
        read_entities(folder / "pick_up_cup-gt.rrd"),
    )


def test_a_segcheck_recording_replaces_a_stale_staging_file_and_scores_every_frame(gt_segcheck):
    folder, report, entities = gt_segcheck
    assert_no_staging_files(folder)  # the next writer of the same recording removed it
    expected = {
        "camera/rgb",
        "camera/gt_seg",
        "camera/pred_seg",
        "binding/cost",
        "where/proposals",
        "metrics/fg_ari",
        "metrics/binding_accuracy",
        "metrics/binding_errors",
    }
    assert expected <= set(entities)
    frames = report["frames"]
    assert len(timed(entities["camera/rgb"], "log_time")) == frames
    assert list(timed(entities["metrics/fg_ari"], "Scalars:scalars").values()) == [[1.0]] * frames
    assert list(timed(entities["metrics/binding_errors"], "Scalars:scalars").values()) == [[0.0]] * frames


def test_ground_truth_proposes_no_background_and_binds_every_object(gt_segcheck):
    _, report, entities = gt_segcheck
    assert not {"where/screened_out", "where/suppressed"} & set(entities)  # nothing to drop
    assert not timed(entities["binding/errors"], "Boxes2D:labels")  # nothing to mark
    shapes = [t[0]["shape"] for t in timed(entities["binding/cost"], "Tensor:data").values()]
    assert len(shapes) == report["frames"] and all(shape == [3, 3] for shape in shapes)  # two cups, the robot


def test_a_segcheck_slot_keeps_its_class_and_colour_in_every_frame(gt_segcheck):
    _, report, entities = gt_segcheck
    bound = [i for i in range(10) if timed(entities.get(f"slots/{i}/bbox", []), "Boxes2D:class_ids")]
    assert len(bound) == 3  # two cups and the robot
    assert not {f"slots/{i}/mask" for i in range(10) if i not in bound} & set(
        entities
    )  # never bound, never logged
    for slot in bound:
        class_ids = timed(entities[f"slots/{slot}/bbox"], "Boxes2D:class_ids")
        assert len(class_ids) == report["frames"] and set(map(tuple, class_ids.values())) == {(slot + 1,)}
        colours = set()
        for blob in timed(entities[f"slots/{slot}/mask"], "EncodedImage:blob").values():
            mask = decode_png(blob[0])
            colours |= {tuple(int(c) for c in px[2::-1]) for px in mask[mask[..., 3] > 0]}
        assert colours == {layout.palette(slot)}


def test_a_correct_replay_through_the_gt_pipeline_is_attributed_to_the_policy(collected):
    data = collected / "demos" / "pick_up_cup.h5"
    attrs, demos = read_demos(data)
    objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
    pipeline = SlotRepresentation.from_demos(data, SlotConfig(WhereConfig("gt", num_slots=4))).pipeline
    slot_objects = reference_slot_objects(pipeline.reference_masks, pipeline.reference_seg, 4)
    assert sorted(slot_objects[slot_objects > 0]) == sorted(objects)
    relevant = [i for i, name in objects.items() if name in task_relevant_objects(attrs["task"])]
    demo = demos[1]
    pipeline.new_episode()
    errors = [
        slot_errors(seg, pipeline(rgb, seg).binding.masks, slot_objects, relevant)
        for rgb, seg in zip(demo.rgb, demo.seg)
    ]
    result = attribute_failure(errors, objects, list(demo.actions), list(demo.actions))
    assert (result.kind, result.step) == (POLICY_ERROR, None)


# ------------------------------------------------------------------ planted errors


def _rgba(colour) -> int:
    """A colour as rerun stores it: one 0xRRGGBBAA integer."""
    red, green, blue = colour
    return (red << 24) | (green << 16) | (blue << 8) | 255


def _disc(shape, cy, cx, r):
    ys, xs = np.mgrid[: shape[0], : shape[1]]
    return (ys - cy) ** 2 + (xs - cx) ** 2 <= r * r


SHAPE = (64, 64)
OBJECTS = {1: "target_cup", 2: "distractor_cup", 3: "robot"}


def scene():
    seg = np.zeros(SHAPE, np.int32)
    seg[_disc(SHAPE, 40, 16, 7)] = 1
    seg[_disc(SHAPE, 40, 48, 7)] = 2
    seg[4:14, 26:38] = 3
    return seg


def slots_of(seg, order):
    return slot_masks_for(seg, order, 4)


def frame_slots(masks, screened_out: bool = False) -> FrameSlots:
    """The slots as bound; with ``screened_out``, one more proposal (a table patch) that
    screening dropped."""
    valid = masks.reshape(len(masks), -1).any(1)
    cost = np.random.default_rng(0).random((len(masks), int(valid.sum()))).astype(np.float32)
    binding = Binding(
        masks,
        valid,
        np.where(valid, np.cumsum(valid) - 1, -1),
        cost,
        np.zeros((len(masks), 4), np.float32),
        np.zeros((len(masks), 2), np.float32),
        valid,
    )
    proposals = masks[valid]
    kept = list(range(len(proposals)))
    if screened_out:
        table = np.zeros((1,) + SHAPE, bool)
        table[0, 55:, :] = True
        proposals = np.concatenate([proposals, table])
    return FrameSlots(binding, proposals, None, [len(kept)] if screened_out else [], [], kept)


GOOD, SWAPPED, WITHOUT_TARGET = (1, 2, 3), (2, 1, 3), (0, 2, 3)


@pytest.fixture(scope="module")
def planted_binding(tmp_path_factory):
    """A segcheck recording of five planted frames: right, right with a proposal screened out,
    two slots swapped, right again, the target missing. Its entities."""
    folder = tmp_path_factory.mktemp("planted")
    seg = scene()
    orders = [GOOD, GOOD, SWAPPED, GOOD, WITHOUT_TARGET]
    with SegcheckRecorder(folder, "synthetic", "gt", OBJECTS) as recorder:
        for index, order in enumerate(orders):
            masks = slots_of(seg, order)
            if index == 0:
                expected = slot_objects_of(reference_assignment(seg, masks, OBJECTS), len(masks))
            frame = frame_slots(masks, screened_out=index == 1)
            errors = slot_errors(seg, masks, expected, OBJECTS, min_iou=0.0, min_pixels=1)
            recorder(
                "demo_0",
                index,
                np.zeros(SHAPE + (3,), np.uint8),
                seg,
                frame,
                1.0,
                errors,
                len(visible_objects(seg, OBJECTS, 1)),
                expected,
            )
    return read_entities(folder / "synthetic-gt.rrd")


def test_a_planted_wrong_binding_and_a_screened_proposal_are_marked_where_they_happen(planted_binding):
    entities = planted_binding
    screened = timed(entities["where/screened_out"], "EncodedImage:blob")
    assert list(screened) == [1] and (decode_png(screened[1][0])[..., 3] > 0).sum() == 9 * 64
    assert sorted(timed(entities["where/screened_out"], "Clear:is_recursive")) == [2]
    errors = timed(entities["binding/errors"], "Boxes2D:labels")
    assert sorted(errors) == [2, 4] and len(errors[2]) == 2
    assert any("target_cup is in slot 1" in text for text in errors[2])
    assert errors[4] == ["target_cup is in no slot (its reference slot: slot 0)"]
    assert sorted(timed(entities["binding/errors"], "Clear:is_recursive")) == [
        3
    ]  # the marks go when the binding is right again


def test_an_emptied_slot_shows_nothing_stale_and_the_scores_follow_the_errors(planted_binding):
    entities = planted_binding
    for path in (
        "slots/0/mask",
        "slots/0/bbox",
        "slots/0/input",
        "slots/0/input/outline",
        "slots/0/input/label",
    ):
        assert sorted(timed(entities[path], "Clear:is_recursive")) == [4], (
            path
        )  # an emptied slot shows nothing stale
    assert list(timed(entities["metrics/binding_errors"], "Scalars:scalars").values()) == [
        [0.0],
        [0.0],
        [2.0],
        [0.0],
        [1.0],
    ]
    accuracy = [v[0] for v in timed(entities["metrics/binding_accuracy"], "Scalars:scalars").values()]
    assert accuracy == pytest.approx([1.0, 1.0, 1 / 3, 1.0, 2 / 3])


def test_a_wrong_slot_says_what_it_should_hold_in_red_while_every_slot_keeps_its_class(planted_binding):
    entities = planted_binding
    # Each slot says what it should hold and what it holds now; a wrong one says so in red, on
    # the camera and on its tile alike.
    for path in ("slots/0/bbox", "slots/0/input/label"):
        labels = timed(entities[path], "Boxes2D:labels")
        colours = timed(entities[path], "Boxes2D:colors")
        assert labels[2] == ["slot 0: reference target_cup, now distractor_cup ✗"], path
        assert [labels[s] for s in (0, 1, 3)] == [["slot 0: target_cup"]] * 3, path
        red = _rgba(layout.ERROR_COLOR)
        assert colours[2] == [red] and all(colours[s] != [red] for s in (0, 1, 3)), path
    assert timed(entities["slots/1/bbox"], "Boxes2D:labels")[2] == [
        "slot 1: reference distractor_cup, now target_cup ✗"
    ]
    for slot in range(3):
        assert set(map(tuple, timed(entities[f"slots/{slot}/bbox"], "Boxes2D:class_ids").values())) == {
            (slot + 1,)
        }


def test_a_wrong_binding_is_a_warning_and_a_miss_an_error_in_the_events(planted_binding):
    entities = planted_binding
    levels = [
        (row["step"], row["TextLog:level"][0])
        for row in entities["events"]
        if row.get("TextLog:level") != ["INFO"]
    ]
    assert levels == [(2, "WARN"), (2, "WARN"), (4, "ERROR")]


@pytest.fixture(scope="module")
def planted_rollout(tmp_path_factory):
    """A rollout recording of three planted steps, the binding right and then swapped, finished
    as a failure with its attribution: the folder, the path finish returned, the attribution and
    the entities."""
    folder = tmp_path_factory.mktemp("rollout")
    seg = scene()
    slot_objects = reference_slot_objects(slots_of(seg, GOOD), seg, 4)
    orders = [GOOD, SWAPPED, SWAPPED]
    expert = np.array([0.5, 0.0, 0.2, 1, 0, 0, 0, 1], np.float32)
    path = folder / "rollout.rrd"
    recorder = RolloutRecorder(path, OBJECTS, num_slots=4, slot_objects=slot_objects)
    errors_seen = []
    for step, order in enumerate(orders):
        masks = slots_of(seg, order)
        errors = slot_errors(seg, masks, slot_objects, [1])
        errors_seen.append(errors)
        obs = {
            "rgb": np.zeros(SHAPE + (3,), np.uint8),
            "seg": seg,
            "proprio": np.array([0.4, 0.0, 0.3, 1, 0, 0, 0, 0.08], np.float32),
        }
        recorder.log_step(
            step,
            0.5 * step,
            obs,
            frame_slots(masks),
            expert + [0.01, 0, 0, 0, 0, 0, 0, 0],
            expert,
            object_poses={"target_cup": [0.5, 0.0, 0.0, 0, 0, 0, 1]},
            errors=errors,
        )
    attribution = attribute_failure(errors_seen, OBJECTS)
    written = recorder.finish(False, attribution)
    return folder, path, written, attribution, read_entities(path)


def test_a_failed_rollout_is_attributed_to_its_first_wrong_step_and_written_whole(planted_rollout):
    folder, path, written, attribution, entities = planted_rollout
    assert attribution.kind == BINDING_ERROR and attribution.step == 1
    assert written == path and path.is_file()
    assert_no_staging_files(folder)
    assert {
        "camera/rgb",
        "camera/gt_seg",
        "camera/pred_seg",
        "slots/0/mask",
        "slots/0/bbox",
        "binding/cost",
        "robot/ee",
        "robot/ee/path",
        "objects/target_cup",
        "policy/action",
        "policy/expert_action",
        "metrics/action_error_m",
    } <= set(entities)


def test_a_rollout_recording_marks_the_first_error_on_both_timelines(planted_rollout):
    *_, entities = planted_rollout
    assert len(timed(entities["policy/action"], "Points3D:positions")) == 3
    first = timed(entities["attribution/first_error"], "TextLog:text")
    assert list(first) == [1] and first[1][0].startswith("binding_error")
    assert [row["sim_time"] for row in entities["attribution/first_error"]] == [
        timed(entities["camera/rgb"], "sim_time")[1]
    ]
    assert list(timed(entities["binding/errors"], "Boxes2D:labels")) == [1, 2]
    assert timed(entities["metrics/success"], "Scalars:scalars") == {2: [0.0]}
    assert [
        round(v[0], 3) for v in timed(entities["metrics/action_error_m"], "Scalars:scalars").values()
    ] == [0.01] * 3


def test_a_discarded_rollout_leaves_no_file(tmp_path):
    recorder = RolloutRecorder(tmp_path / "rollout.rrd", OBJECTS, num_slots=2)
    recorder.log_step(0, 0.0, {"rgb": np.zeros(SHAPE + (3,), np.uint8), "proprio": np.zeros(8, np.float32)})
    recorder.discard()
    assert os.listdir(tmp_path) == []


def test_rollout_recordings_fit_the_size_budget(collected, tmp_path):
    """A rollout recording of real 128² frames through the GT pipeline, every step logged as the
    rollout loop logs it: its fixed cost plus 100 frames' worth stays within the same budget as
    the collect and segcheck recordings."""
    data = collected / "demos" / "pick_up_cup.h5"
    attrs, demos = read_demos(data)
    objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
    pipeline = SlotRepresentation.from_demos(data, SlotConfig(WhereConfig("gt", num_slots=4))).pipeline
    slot_objects = reference_slot_objects(pipeline.reference_masks, pipeline.reference_seg, 4)
    frames = [
        (rgb, seg, action) for demo in demos for rgb, seg, action in zip(demo.rgb, demo.seg, demo.actions)
    ]
    sizes = {}
    for steps in (len(frames) // 2, len(frames)):
        path = tmp_path / f"rollout-{steps}.rrd"
        recorder = RolloutRecorder(path, objects, 4, slot_objects)
        pipeline.new_episode()
        for step, (rgb, seg, action) in enumerate(frames[:steps]):
            frame = pipeline(rgb, seg)
            errors = slot_errors(seg, frame.binding.masks, slot_objects, [1])
            obs = {"rgb": rgb, "seg": seg, "proprio": np.r_[action[:7], 0.08].astype(np.float32)}
            poses = {"target_cup": [0.5, 0.0, 0.0, 0, 0, 0, 1]}
            recorder.log_step(step, 0.5 * step, obs, frame, action, action, poses, errors)
        sizes[steps] = recorder.finish(True).stat().st_size
    (few, small), (many, large) = sorted(sizes.items())
    per_frame = (large - small) / (many - few)
    assert per_frame > 0  # the sizes were measured
    assert small + (100 - few) * per_frame <= MAX_BYTES_PER_100_FRAMES, (small, per_frame)
