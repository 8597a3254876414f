"""Do a segmenter's part masks carry an object's heading that its whole GT mask's box cannot?

    python benchmarks/part_boxes.py RUN_FOLDER [--tasks close_laptop_lid close_box] [--out reports/probe/part-boxes.md]

A ground-truth mask covers a whole object, an articulated one's every link included; the
weight-free segmenter often splits it into parts (a laptop's screen and its base). On the first
frame of every demo in ``RUN_FOLDER/demos/``, for every object whose heading the task
randomises, a random forest predicts the heading from

- the box of the object's GT mask (what a `pocr/gt-*` slot locates);
- the boxes of the segmenter's bound masks that lie mostly on the object (more than half of each
  mask's pixels), the 4 largest, each with its share of the object's area (what a
  `pocr/felzenszwalb-*` policy sees of it);

scored by 5-fold cross-validated R² of the signed heading, its sine and cosine, and its
magnitude (as ``benchmarks/heading_probe.py`` scores the GT slot's features). The heading is
drawn over the whole circle for these objects, so its sine and cosine say what the signed angle's
wrap-around hides: the cosine (towards or away from the camera) and the sine (to which side).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from sklearn.ensemble import RandomForestRegressor  # noqa: E402
from sklearn.model_selection import cross_val_score  # noqa: E402

from pocr_bench.bench.rows import git_commit  # noqa: E402
from pocr_bench.bench.segcheck import where_pipeline_for  # noqa: E402
from pocr_bench.demos.reader import read_demos  # noqa: E402
from pocr_bench.errors import UsageError  # noqa: E402
from pocr_bench.io import write_text_atomic  # noqa: E402
from pocr_bench.learn.inputs import randomised_headings  # noqa: E402
from pocr_bench.task.spec import load_task  # noqa: E402

PARTS = 4  # the largest part masks kept per object
TARGETS = ("signed", "sin", "cos", "magnitude")


def _box(mask: np.ndarray) -> list[float]:
    """x0, y0, x1, y1 of a mask, in fractions of the image."""
    ys, xs = np.nonzero(mask)
    height, width = mask.shape
    return [xs.min() / width, ys.min() / height, xs.max() / width, ys.max() / height]


def _part_features(masks: list[np.ndarray], object_mask: np.ndarray) -> tuple[list[float], int]:
    """The boxes and area shares of the masks mostly on the object, largest first, zero-padded to
    :data:`PARTS`; and how many such masks there were."""
    parts = sorted(
        (m for m in masks if m.sum() and (m & object_mask).sum() > m.sum() / 2), key=lambda m: -m.sum()
    )
    features = [_box(m) + [m.sum() / object_mask.sum()] for m in parts[:PARTS]]
    features += [[0.0] * 5] * (PARTS - len(features))
    return sum(features, []), len(parts)


def probe_task(task: str, folder: Path, where: str) -> list[dict]:
    spec = load_task(task)
    data = folder / "demos" / f"{task}.h5"
    read = read_demos(data)
    ids = {name: int(i) for i, name in json.loads(read.attrs["objects"]).items()}
    pipeline = where_pipeline_for(data, read, where)
    objects = [(i, o) for i, (o, drawn) in enumerate(zip(spec.objects, randomised_headings(spec))) if drawn]
    seen = {o.name: {"whole": [], "parts": [], "count": [], "yaw": []} for _, o in objects}
    for demo in read.demos:
        pipeline.new_episode()
        masks = [np.asarray(m, dtype=bool) for m in pipeline(demo.rgb[0], demo.seg[0]).binding.masks]
        for index, obj in objects:
            object_mask = demo.seg[0] == ids[obj.name]
            if not object_mask.any():
                continue
            parts, count = _part_features(masks, object_mask)
            x_axis = Rotation.from_quat(demo.object_poses[0, index, 3:7]).apply([1.0, 0.0, 0.0])
            entry = seen[obj.name]
            entry["whole"].append(_box(object_mask))
            entry["parts"].append(parts)
            entry["count"].append(count)
            entry["yaw"].append(np.arctan2(x_axis[1], x_axis[0]))
    results = []
    for name, entry in seen.items():
        yaw = np.array(entry["yaw"])
        targets = {"signed": yaw, "sin": np.sin(yaw), "cos": np.cos(yaw), "magnitude": np.abs(yaw)}
        r2 = {}
        for feature in ("whole", "parts"):
            x = np.array(entry[feature])
            for target, values in targets.items():
                model = RandomForestRegressor(200, random_state=0, n_jobs=1)
                r2[f"{feature} {target}"] = float(
                    cross_val_score(model, x, values, cv=5, scoring="r2").mean()
                )
        results.append(
            {
                "task": task,
                "object": name,
                "where": where,
                "demos": len(yaw),
                "parts_mean": float(np.mean(entry["count"])),
                "r2": r2,
            }
        )
        print(f"{task} {name}: " + ", ".join(f"{k} {v:+.2f}" for k, v in r2.items()), flush=True)
    return results


def markdown(results: list[dict]) -> str:
    lines = [
        "| task | object | demos | segmenter masks on it (mean) | "
        + " | ".join(f"{t}: GT box / part boxes" for t in TARGETS)
        + " |",
        "|---|---|---|---|" + "---|" * len(TARGETS),
    ]
    for r in results:
        cells = [f"{r['r2']['whole ' + t]:+.2f} / {r['r2']['parts ' + t]:+.2f}" for t in TARGETS]
        lines.append(
            f"| `{r['task']}` | {r['object']} | {r['demos']} | {r['parts_mean']:.1f} | "
            + " | ".join(cells)
            + " |"
        )
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a study run's folder, with demos/")
    parser.add_argument("--tasks", nargs="+", default=["close_laptop_lid", "close_box"])
    parser.add_argument(
        "--where", default="felzenszwalb", help="the segmenter (default: the weight-free one)"
    )
    parser.add_argument("--out", type=Path, help="write the table (markdown) and its .json here")
    args = parser.parse_args()
    missing = [t for t in args.tasks if not (args.folder / "demos" / f"{t}.h5").is_file()]
    if missing:
        print(
            f"part_boxes: {args.folder}/demos has no demos of {', '.join(missing)}: pass a study run's folder",
            file=sys.stderr,
        )
        sys.exit(2)
    try:
        results = [r for task in args.tasks for r in probe_task(task, args.folder, args.where)]
    except UsageError as error:  # an unknown segmenter, or a demo file this code cannot read
        print(f"part_boxes: {error}", file=sys.stderr)
        sys.exit(2)
    table = markdown(results)
    print(table)
    if args.out:
        title = (
            "# Part masks against the whole GT mask: 5-fold R² of each object's heading at the first frame\n\n"
            f"`benchmarks/part_boxes.py` at commit `{git_commit()[:7]}`, the demos of `{args.folder.name}`, "
            f"segmenter `{args.where}`.\n\n"
        )
        write_text_atomic(args.out, title + table)
        write_text_atomic(args.out.with_suffix(".json"), json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
