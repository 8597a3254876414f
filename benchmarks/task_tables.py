"""The ceiling and separation tables of reports/tasks.md, from result rows.

    python benchmarks/task_tables.py NEW_ROWS.json OLD_ROWS.json

``NEW_ROWS`` are the runs on the tasks as they are (reports/tasks/rows.json); ``OLD_ROWS`` the
study's on the earlier task definitions (reports/earlier/study/rows.json). Final success over each run's
50 final rollouts, in %; the ceiling is mean ± standard error over seeds.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pocr_bench.bench.paper import TASKS  # noqa: E402

METHODS = (
    "state",
    "pocr/gt-none",
    "pocr/gt-effnet",
    "pocr/felzenszwalb-effnet",
    "effnet",
    "scratch",
    "vima/gt",
)
NOVEL = "pick_up_cup_novel_distractors"


def _rows(path: str) -> list[dict]:
    with open(path) as file:
        return [
            row for row in json.load(file) if row.get("status") == "done" and row.get("demos", 100) == 100
        ]


def _success(rows, task, method, seed, key="final_success"):
    found = [r for r in rows if r["task"] == task and r["method"] == method and r["seed"] == seed]
    return 100 * found[0][key] if found and found[0].get(key) is not None else None


def ceiling(rows) -> str:
    lines = ["| task | seed 0 | seed 1 | seed 2 | mean ± s.e. |", "|---|---|---|---|---|"]
    for task, key in [(t, "final_success") for t in TASKS] + [(NOVEL, "novel_final_success")]:
        source = "pick_up_cup" if task == NOVEL else task
        values = [_success(rows, source, "state", seed, key) for seed in (0, 1, 2)]
        known = [v for v in values if v is not None]
        spread = (
            f"{statistics.mean(known):.1f} ± {statistics.stdev(known) / len(known) ** 0.5:.1f}"
            if len(known) > 1
            else "-"
        )
        cells = " | ".join("-" if v is None else f"{v:.0f}" for v in values)
        lines.append(f"| `{task}` | {cells} | {spread} |")
    return "\n".join(lines)


def separation(new, old) -> str:
    header = " | ".join(f"`{t}`" for t in (*TASKS, NOVEL))
    lines = [f"| method | {header} |", "|---|" + "---|" * (len(TASKS) + 1)]
    for method in METHODS:
        cells = []
        for task, key in [(t, "final_success") for t in TASKS] + [(NOVEL, "novel_final_success")]:
            source = "pick_up_cup" if task == NOVEL else task
            now, before = _success(new, source, method, 0, key), _success(old, source, method, 0, key)
            cells.append(
                f"{'-' if now is None else f'{now:.0f}'} ({'-' if before is None else f'{before:.0f}'})"
            )
        lines.append(f"| `{method}` | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> None:
    new_path, old_path = (argv or sys.argv[1:])[:2]
    new, old = _rows(new_path), _rows(old_path)
    print(ceiling(new))
    print()
    print(separation(new, old))


if __name__ == "__main__":
    main()
