"""Size and logging time of the rerun recordings at 128² (budget: 1 MB per 100 frames).

    python benchmarks/rerun_sizes.py [--task pick_up_cup] [--demos 10] [--where gt felzenszwalb]

1. ``collect --rerun``: one file per demo.
2. ``segcheck --rerun``: one file per check, for each segmenter asked for.
3. A rollout recording: demo 0's stored frames replayed through ``RolloutRecorder`` with the
   ground-truth where pipeline (slots, masks, cost matrix) and the demo's actions as both the
   policy's and the expert's.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pocr_bench.bench.segcheck import run_segcheck  # noqa: E402
from pocr_bench.demos.dataset import collect  # noqa: E402
from pocr_bench.demos.reader import read_demos  # noqa: E402
from pocr_bench.learn.attribution import reference_slot_objects, task_relevant_objects  # noqa: E402
from pocr_bench.learn.representations import SlotConfig, SlotRepresentation  # noqa: E402
from pocr_bench.viz.recorders import DemoRecorder, RolloutRecorder, SegcheckRecorder  # noqa: E402
from pocr_bench.where.metrics import slot_errors  # noqa: E402
from pocr_bench.where.pipeline import WhereConfig  # noqa: E402


def line(what: str, paths: list[Path], frames: int, seconds: float) -> str:
    size = sum(p.stat().st_size for p in paths)
    return (
        f"{what:28s} {len(paths):3d} file(s) {frames:5d} frames {size / 1e6:6.2f} MB = "
        f"{size / frames * 100 / 1e6:5.2f} MB per 100 frames  ({seconds:.1f} s)"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="pick_up_cup")
    parser.add_argument("--demos", type=int, default=10)
    parser.add_argument("--where", nargs="+", default=["gt"])
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="rerun-sizes-"))
    start = time.perf_counter()
    recorder = DemoRecorder(root / "collect")
    report = collect(args.task, args.demos, 0, root / "demos", 128, progress=False, recorder=recorder)
    print(line("collect (per demo)", recorder.written, report.frames, time.perf_counter() - start))
    attrs, demos = read_demos(report.path)
    objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
    for where in args.where:
        start = time.perf_counter()
        with SegcheckRecorder(root / "segcheck", attrs["task"], where, objects) as checker:
            check = run_segcheck(report.path, where, recorder=checker)
        print(
            line(
                f"segcheck {where} (per check)", checker.written, check["frames"], time.perf_counter() - start
            )
        )
    representation = SlotRepresentation.from_demos(report.path, SlotConfig(WhereConfig("gt")))
    representation.new_episode()
    demo = demos[0]
    start = time.perf_counter()
    pipeline = representation.pipeline
    num_slots = pipeline.num_slots  # as the runner records rollouts
    relevant = [i for i, name in objects.items() if name in task_relevant_objects(attrs["task"])]
    slot_objects = reference_slot_objects(pipeline.reference_masks, pipeline.reference_seg, num_slots)
    rollout = RolloutRecorder(root / "rollout" / "rollout.rrd", objects, num_slots, slot_objects)
    for step, (rgb, seg, proprio, action) in enumerate(zip(demo.rgb, demo.seg, demo.proprio, demo.actions)):
        frame = representation.step(rgb, seg)["frame"]
        errors = slot_errors(seg, frame.binding.masks, slot_objects, relevant)
        obs = {"rgb": rgb, "seg": seg, "proprio": proprio}
        rollout.log_step(step, 0.5 * step, obs, frame, action, action, errors=errors)
    print(line("rollout (per episode)", [rollout.finish(True)], len(demo.rgb), time.perf_counter() - start))
    layouts = sorted(root.glob("*/*.rbl"))
    print(
        f"layout files (one per folder): {', '.join(f'{p.name} {p.stat().st_size / 1e3:.0f} KB' for p in layouts)}"
    )
    print(f"recordings in {root}")


if __name__ == "__main__":
    main()
