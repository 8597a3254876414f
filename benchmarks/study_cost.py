"""What a committed sweep's runs cost, from the stage timings in its rows, and an estimate of a quiet rerun.

    python benchmarks/study_cost.py [reports/study/rows.json] [--workers 2] [--instead FILE ...]

The manifest records each invocation's wall time, pauses and neighbours included. This reads the
runs' own stage timings instead: per method, the core-seconds of demos, encoding and training with
evaluation, and the sweep's time on ``--workers`` with no idle time. The estimate assumes every cell's
seeds trained and evaluated as fast as its fastest one (the encodings as timed, since only a
cell's first run encodes): what today's code would need if nothing slowed any of its runs.

``--instead FILE``: the runs of another sweep (a rows.json, or a sensitivity's JSON from a report's
``sensitivity/``) in place of the same jobs' runs, e.g. what the study would cost with its
slot-level Scratch rows made at another input size, or with runs remade on a quiet machine.
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import pocr_bench  # noqa: E402, F401  (first: numpy and torch pick their CPU kernels as they load)

# isort: split

from pocr_bench.bench.rows import row_problem  # noqa: E402
from pocr_bench.io import read_json  # noqa: E402


def hours(seconds: float) -> str:
    hour, minute = divmod(round(seconds / 60), 60)
    return f"{hour} h {minute} min"


def job_of(row: dict) -> tuple:
    return row["task"], row["method"], row["seed"], row["demos"]


def read_rows(parser: argparse.ArgumentParser, path: Path) -> list[dict]:
    """A rows.json's rows, or a sensitivity JSON's (``{"setting": ..., "rows": [...]}``)."""
    try:
        rows = read_json(path)
        if isinstance(rows, dict) and isinstance(rows.get("setting"), str):
            rows = rows.get("rows")
        if not isinstance(rows, list):
            raise ValueError("not a list of rows")
        problem = next(filter(None, map(row_problem, rows)), None)
        if problem:
            raise ValueError(f"a row {problem}")
    except (OSError, ValueError) as error:
        parser.error(f"{path} is not a report's rows.json ({error}): pass one, e.g. reports/study/rows.json")
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rows", nargs="?", default="reports/study/rows.json", type=Path)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--instead", nargs="+", default=[], type=Path, metavar="FILE")
    args = parser.parse_args()
    if args.workers < 1:
        parser.error(f"--workers {args.workers}: at least 1")
    rows = [row for row in read_rows(parser, args.rows) if row.get("timings")]
    for path in args.instead:
        replacing = {job_of(row): row for row in read_rows(parser, path) if row.get("timings")}
        kept = [row for row in rows if job_of(row) not in replacing]
        print(f"{len(rows) - len(kept)} of the runs in place of their jobs' from {path}")
        rows = kept + list(replacing.values())
    stages: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    train_eval: dict[tuple[str, str, int], list[float]] = defaultdict(list)
    for row in rows:
        for stage, seconds in row["timings"].items():
            stages[row["method"]][stage] += seconds
        train_eval[row["method"], row["task"], row["demos"]].append(row["timings"]["train_eval_s"])

    print(f"{len(rows)} timed runs in {args.rows}: core-seconds by stage")
    names = sorted({stage for per_method in stages.values() for stage in per_method})
    print(f"  {'method':38s}" + "".join(f"{name:>14s}" for name in names) + f"{'total':>10s}")
    for method, per_method in sorted(stages.items(), key=lambda item: -sum(item[1].values())):
        figures = "".join(f"{per_method.get(name, 0.0):14.0f}" for name in names)
        print(f"  {method:38s}{figures}{sum(per_method.values()):10.0f}")
    total = sum(sum(per_method.values()) for per_method in stages.values())
    others = total - sum(stages[method]["train_eval_s"] for method in stages)
    fastest = sum(len(seconds) * min(seconds) for seconds in train_eval.values())
    print(f"all stages: {total:.0f} core-s, {hours(total / args.workers)} on {args.workers} workers")
    print(
        f"every cell as fast as its fastest seed: {fastest + others:.0f} core-s "
        f"(training and evaluation {fastest:.0f}), {hours((fastest + others) / args.workers)} "
        f"on {args.workers} workers"
    )


if __name__ == "__main__":
    main()
