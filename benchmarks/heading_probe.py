"""Can a frozen "what" carry what boxes cannot? A probe from each object's slot to its heading.

    python benchmarks/heading_probe.py RUN_FOLDER [--tasks ...] [--out reports/probe/heading.md]

``RUN_FOLDER`` is a study run's folder (its ``demos/`` and ``cache/``): the slots of
``pocr/gt-effnet`` are read through the run's own code path and cache, so nothing is encoded
twice. For every object whose heading the task randomises, on the first frame of every demo
(the heading the policy must plan from), a random forest predicts the signed heading and its
magnitude from the object's slot, scored by 5-fold cross-validated R² (as
``benchmarks/box_headings.py`` does from the box). The slot's features, each alone:

- its bounding box (the "where" every slot method has);
- the whole frozen embedding (1280 numbers);
- the embedding on its leading 4 and 16 principal components, fitted on every valid slot of
  every frame, as the policy's reduction is (``what.pca_dims``);
- 4 components fitted on this slot's own embeddings alone (per slot).

An elongated object's box shows how far it is turned but not which way (a mirror-image pose has
the same box): where an embedding's signed R² is well above the box's, the "what" carries
heading that the box cannot.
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
import torch  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402
from sklearn.ensemble import RandomForestRegressor  # noqa: E402
from sklearn.model_selection import cross_val_score  # noqa: E402

from pocr_bench.bench.methods import get_method  # noqa: E402
from pocr_bench.bench.paper import TASKS  # noqa: E402
from pocr_bench.bench.presets import PRESETS  # noqa: E402
from pocr_bench.bench.rows import git_commit  # noqa: E402
from pocr_bench.demos.reader import read_demos  # noqa: E402
from pocr_bench.io import write_text_atomic  # noqa: E402
from pocr_bench.learn.inputs import randomised_headings  # noqa: E402
from pocr_bench.task.spec import load_task  # noqa: E402

FEATURES = ("box", "whole", "pca-4", "pca-16", "pca-4 per slot")


def _components(fit_on: np.ndarray, dims: int):
    """The projection onto the ``dims`` leading principal components of ``fit_on``."""
    mean = fit_on.mean(0)
    _, _, vt = np.linalg.svd(fit_on - mean, full_matrices=False)
    return lambda values: (values - mean) @ vt[:dims].T


def _slot_of(masks: np.ndarray, object_mask: np.ndarray) -> int | None:
    """The slot whose mask covers most of the object's ground-truth mask (None: none does)."""
    overlap = (masks & object_mask[None]).reshape(len(masks), -1).sum(1)
    return int(overlap.argmax()) if overlap.max() > 0 else None


def probe_task(task: str, folder: Path) -> list[dict]:

    spec = load_task(task)
    headings = randomised_headings(spec)
    if not any(headings):
        return []
    config = PRESETS["study"].config
    data = folder / "demos" / f"{task}.h5"
    read = read_demos(data)
    ids = {name: int(i) for i, name in json.loads(read.attrs["objects"]).items()}
    arrays = {}
    for name in ("pocr/gt-effnet", "pocr/gt-scratch"):  # embeddings; the same slots' masks
        method = get_method(name)
        arrays[name], _ = method.kind.encode_demos(method, config, task, data, read, folder / "cache", None)
    embeddings, valid = arrays["pocr/gt-effnet"]["embeddings"], arrays["pocr/gt-effnet"]["valid"]
    boxes, masks = arrays["pocr/gt-effnet"]["locations"], arrays["pocr/gt-scratch"]["masks"]
    shared = {d: _components(embeddings[valid], d) for d in (4, 16)}
    per_slot = [_components(embeddings[:, s][valid[:, s]], 4) for s in range(valid.shape[1])]
    first = np.cumsum([0] + [len(d.rgb) for d in read.demos[:-1]])  # each demo's first frame
    results = []
    for index, (obj, randomised) in enumerate(zip(spec.objects, headings)):
        if not randomised:
            continue
        rows, yaws = [], []
        for demo, frame in zip(read.demos, first):
            slot = _slot_of(masks[frame], demo.seg[0] == ids[obj.name])
            if slot is None:
                continue
            x_axis = Rotation.from_quat(demo.object_poses[0, index, 3:7]).apply([1.0, 0.0, 0.0])
            yaws.append(np.arctan2(x_axis[1], x_axis[0]))
            rows.append((frame, slot))
        frames, slots = map(np.array, zip(*rows))
        vectors = embeddings[frames, slots]
        features = {
            "box": boxes[frames, slots],
            "whole": vectors,
            "pca-4": shared[4](vectors),
            "pca-16": shared[16](vectors),
            "pca-4 per slot": np.stack([per_slot[s](v) for v, s in zip(vectors, slots)]),
        }
        yaws = np.array(yaws)
        scores = {}
        for label, x in features.items():
            for kind, target in (("signed", yaws), ("magnitude", np.abs(yaws))):
                model = RandomForestRegressor(200, random_state=0, n_jobs=1)
                scores[(label, kind)] = float(cross_val_score(model, x, target, cv=5, scoring="r2").mean())
        results.append(
            {
                "task": task,
                "object": obj.name,
                "yaw_deg": list(obj.spawn.yaw_deg),
                "demos": len(yaws),
                "r2": {f"{label} {kind}": value for (label, kind), value in scores.items()},
            }
        )
        print(
            f"{task} {obj.name}: "
            + ", ".join(f"{label} {scores[(label, 'signed')]:+.2f}" for label in FEATURES),
            flush=True,
        )
    return results


def markdown(results: list[dict]) -> str:
    lines = [
        "| task | object | demos | " + " | ".join(f"{f}: signed / magnitude" for f in FEATURES) + " |",
        "|---|---|---|" + "---|" * len(FEATURES),
    ]
    for r in results:
        cells = [f"{r['r2'][f + ' signed']:+.2f} / {r['r2'][f + ' magnitude']:+.2f}" for f in FEATURES]
        lines.append(f"| `{r['task']}` | {r['object']} | {r['demos']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _finished(out: Path | None, folder: Path) -> dict[str, list[dict]]:
    """Task -> results already in ``out``'s .json from the same run folder: a probe killed part
    way resumes at the next task."""
    if out is None or not out.with_suffix(".json").exists():
        return {}
    try:
        earlier = json.loads(out.with_suffix(".json").read_text())
        done = {}
        for result in earlier:
            if result["folder"] == folder.name:
                done.setdefault(result["task"], []).append(result)
    except (ValueError, KeyError, TypeError) as error:
        print(
            f"heading_probe: {out.with_suffix('.json')} is not a probe's results ({error!r}): delete it to start again",
            file=sys.stderr,
        )
        sys.exit(2)
    return done


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="a study run's folder, with demos/ and cache/")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument(
        "--out", type=Path, help="write the table (markdown) and its .json here, task by task"
    )
    args = parser.parse_args()
    # The encodings are cached per thread count, and a study's workers run one thread each: with
    # more, every slot would be encoded again instead of read from the study's cache.
    torch.set_num_threads(1)

    by_task = _finished(args.out, args.folder)
    for task in args.tasks:
        if task in by_task:
            print(f"{task}: read back from {args.out.with_suffix('.json')}", flush=True)
            continue
        by_task[task] = [r | {"folder": args.folder.name} for r in probe_task(task, args.folder)]
        if args.out:
            _write(args.out, args.folder, [r for t in args.tasks if t in by_task for r in by_task[t]])
    results = [r for task in args.tasks for r in by_task[task]]
    print(markdown(results))


def _write(out: Path, folder: Path, results: list[dict]) -> None:
    tasks = list(dict.fromkeys(r["task"] for r in results))
    title = (
        "# Heading probe: 5-fold R² of each object's heading at the first frame, from its GT slot\n\n"
        f"`benchmarks/heading_probe.py` at commit `{git_commit()[:7]}`, demos and caches of "
        f"`{folder.name}`, tasks with a randomised heading: {', '.join(tasks)}.\n\n"
    )
    write_text_atomic(out, title + markdown(results))
    write_text_atomic(out.with_suffix(".json"), json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
