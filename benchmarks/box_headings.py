"""How much of an object's heading its bounding box shows: the question behind a box-only slot.

    python benchmarks/box_headings.py DEMOS.h5

For every object whose heading the task randomises, a random forest predicts the heading at
reset (signed, and its magnitude) from the object's axis-aligned box in the first frame (corners
and aspect ratio), scored by 5-fold cross-validated R². An elongated object's box shows how far
it is turned but not which way: a mirror-image pose has the same box.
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

from pocr_bench.demos.reader import read_demos  # noqa: E402
from pocr_bench.learn.inputs import randomised_headings  # noqa: E402
from pocr_bench.task.spec import load_task  # noqa: E402


def main():

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="a demo file written by `pocr-bench collect`")
    args = parser.parse_args()
    attrs, demos = read_demos(args.data)
    task = load_task(attrs["task"])
    ids = {name: int(i) for i, name in json.loads(attrs["objects"]).items()}
    print(
        f"{attrs['task']}: {len(demos)} demos, heading at reset from the object's box (5-fold R², random forest)"
    )
    for index, (spec, randomised) in enumerate(zip(task.objects, randomised_headings(task))):
        if not randomised:
            continue
        boxes, yaws = [], []
        for demo in demos:
            ys, xs = np.nonzero(demo.seg[0] == ids[spec.name])
            width, height = xs.max() - xs.min() + 1, ys.max() - ys.min() + 1
            boxes.append([xs.min(), ys.min(), xs.max(), ys.max(), width / height])
            x_axis = Rotation.from_quat(demo.object_poses[0, index, 3:7]).apply([1.0, 0.0, 0.0])
            yaws.append(np.arctan2(x_axis[1], x_axis[0]))
        boxes, yaws = np.array(boxes, dtype=float), np.array(yaws)
        scores = {}
        for label, target in (("signed", yaws), ("magnitude", np.abs(yaws))):
            model = RandomForestRegressor(200, random_state=0)
            scores[label] = cross_val_score(model, boxes, target, cv=5, scoring="r2").mean()
        print(
            f"  {spec.name:14s} yaw {spec.spawn.yaw_deg[0]:+.0f}..{spec.spawn.yaw_deg[1]:+.0f} deg: "
            f"R² signed {scores['signed']:+.2f}, magnitude {scores['magnitude']:+.2f}"
        )


if __name__ == "__main__":
    main()
