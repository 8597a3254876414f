"""``pocr-bench explain``: what would have fixed each failed rollout of a finished run.

For every finished row, the run's policy is trained again (the same code, configuration and seed
give the same policy) and its final evaluation rolled out again; the replayed evaluation must
give the row's success rate, or the row is not explained. Each failed rollout is then replayed
with one part swapped for its oracle (:mod:`pocr_bench.learn.replay`): from the step where the
first-error attribution saw an error (step 0 for a policy error), and from step 0 for the masks
and the binding. A failure is "fixed by X" when a replay with X succeeds. Methods without slots
have no masks or binding to swap: only the expert's keyframe applies, and the explanation says so.

Each run's explanation is written to ``<out>/explain/<row>.json`` as it finishes and read back on
the next invocation (keyed by the row's hash), so an interrupted ``explain`` resumes.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..io import write_json_atomic
from ..learn.replay import SWAPS, WHERE_SWAPS
from .methods import get_method
from .sweep import (
    Job,
    Preset,
    config_hash,
    keyframe_budget,
    row_path,
    row_problem,
    training_inputs,
    with_keyframe_budget,
)

FIXES = (*SWAPS, "none", "more_than_one")


def finished_rows(preset: Preset, out: Path) -> list[tuple[Job, dict]]:
    """The run folder's finished rows of ``preset``'s jobs; a row whose hash this code does not
    give is refused (it was made by other code or settings, and its policy cannot be retrained)."""
    from .sweep import jobs_of

    found = []
    for job in jobs_of(preset):
        path = row_path(out, job)
        if not path.is_file():
            continue
        try:
            row = json.loads(path.read_text())
        except (OSError, ValueError) as error:
            raise UsageError(f"{path} cannot be read ({error}): run the sweep again to redo it") from None
        if not isinstance(row, dict) or row.get("status") != "done":
            continue  # skipped, or damaged: `run` redoes it, and nothing of it can be explained
        if row.get("config_hash") != config_hash(preset.config, job):
            raise UsageError(
                f"{path} was made by other code or settings (its hash {row.get('config_hash')} is not "
                f"{config_hash(preset.config, job)}): explain it with the code and --preset that made it"
            )
        if row_problem(row):
            raise UsageError(f"{path} {row_problem(row)}: run the sweep again to redo it (`pocr-bench run`)")
        found.append((job, row))
    if not found:
        raise UsageError(f"{out} holds no finished rows of this preset: run it first (`pocr-bench run`)")
    return found


def explain_run(preset: Preset, job: Job, row: dict, out: Path, weights_dir=None) -> dict:
    """One run's failures, each replayed with every swap that applies."""
    from .. import make_env
    from ..learn.evaluate import evaluate, evaluation_seeds
    from ..learn.replay import replay

    method = get_method(job.method)
    config = preset.config
    frames, observer, demos, _ = training_inputs(preset, job, method, out, weights_dir)
    policy, _ = frames.train(method, config, job.seed)
    env = make_env(
        with_keyframe_budget(job.task, keyframe_budget(demos[: job.demos])), image_size=config.data.image_size
    )
    try:
        seeds = evaluation_seeds(config.evaluation.final_episodes)
        original = evaluate([env], policy, observer, seeds)
        if not np.isclose(original.success_rate, row["final_success"]):
            raise UsageError(
                f"{row_path(out, job).name}: its final evaluation replayed gives {original.success_rate:.3f}, "
                f"the row {row['final_success']:.3f}: the policy was not reproduced (another machine's "
                "sums?); explain runs on the machine that made them"
            )
        slots = method.representation == "slots"
        labels = iter(original.attributions)
        failures = []
        for seed, success in zip(seeds, original.successes):
            if success:
                continue
            label = next(labels) if slots else None
            first = label.step if label is not None and label.step is not None else 0
            starts = {(swap, first) for swap in (SWAPS if slots else ("expert_keyframe",))}
            starts |= {(swap, 0) for swap in WHERE_SWAPS} if slots else set()
            replays = [replay(env, policy, observer, seed, swap, start) for swap, start in sorted(starts)]
            fixed_by = sorted({r.swap for r in replays if r.made and r.success})
            failures.append(
                {
                    "seed": seed,
                    "label": label.kind if label is not None else None,
                    "label_step": label.step if label is not None else None,
                    "replays": [
                        {"swap": r.swap, "start": r.start, "made": r.made, "success": r.success}
                        for r in replays
                    ],
                    "fixed_by": fixed_by,
                }
            )
    finally:
        env.close()
    return {
        "task": job.task,
        "method": job.method,
        "seed": job.seed,
        "config_hash": row["config_hash"],
        "final_success": row["final_success"],
        "swaps": list(SWAPS if slots else ("expert_keyframe",)),
        "note": None if slots else "no slots: only the expert's keyframe can be swapped",
        "failures": failures,
    }


def explain(preset: Preset, out: Path, weights_dir=None, progress: bool = True) -> list[dict]:
    """Every finished run's explanation, resuming from those already written."""
    from tqdm import tqdm

    rows = finished_rows(preset, out)
    explained = []
    for job, row in tqdm(rows, desc="explain", unit="run", disable=not progress):
        path = out / "explain" / f"{row_path(out, job).stem}.json"
        previous = json.loads(path.read_text()) if path.is_file() else None
        if previous is not None and previous.get("config_hash") == row["config_hash"]:
            explained.append(previous)
            continue
        result = explain_run(preset, job, row, out, weights_dir)
        write_json_atomic(path, result)
        explained.append(result)
    return explained


def cell_table(explained: list[dict]) -> list[dict]:
    """Per task x method, over its failures (all seeds): the share fixed by each swap, by none, by
    more than one (95 % Wilson intervals), and how often each first-error label is fixed by the
    swap that names its part."""
    cells: dict[tuple, list] = {}
    for run in explained:
        cells.setdefault((run["task"], run["method"]), []).extend(run["failures"])
    table = []
    for (task, method), failures in sorted(cells.items()):
        n = len(failures)
        entry = {"task": task, "method": method, "failures": n}
        for fix in FIXES:
            count = sum(_fixed(f, fix) for f in failures)
            entry[fix] = {"count": count, "share": count / n if n else None, "ci95": _wilson(count, n)}
        for label, swap in (("segmentation_miss", "gt_masks"), ("binding_error", "gt_binding")):
            labelled = [f for f in failures if f["label"] == label]
            agreeing = sum(swap in f["fixed_by"] for f in labelled)
            entry[f"{label}_fixed_by_{swap}"] = {"count": agreeing, "of": len(labelled)}
        table.append(entry)
    return table


def _fixed(failure: dict, fix: str) -> bool:
    if fix == "none":
        return not failure["fixed_by"]
    if fix == "more_than_one":
        return len(failure["fixed_by"]) > 1
    return fix in failure["fixed_by"]


def _wilson(count: int, n: int, z: float = 1.96) -> list[float] | None:
    if n == 0:
        return None
    share = count / n
    centre = (share + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(share * (1 - share) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [round(float(centre - half), 4), round(float(centre + half), 4)]


def markdown(table: list[dict]) -> str:
    lines = [
        "| task | method | failures | fixed by GT masks | by GT binding | by the expert's keyframe | by none "
        "| by more than one | misses fixed by GT masks | binding errors fixed by GT binding |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in table:

        def cell(fix):
            value = e[fix]
            if value["share"] is None:
                return "-"
            low, high = value["ci95"]
            return f"{100 * value['share']:.0f} % [{100 * low:.0f}, {100 * high:.0f}]"

        miss, bound = e["segmentation_miss_fixed_by_gt_masks"], e["binding_error_fixed_by_gt_binding"]
        lines.append(
            f"| {e['task']} | {e['method']} | {e['failures']} | {cell('gt_masks')} | {cell('gt_binding')} "
            f"| {cell('expert_keyframe')} | {cell('none')} | {cell('more_than_one')} "
            f"| {miss['count']} of {miss['of']} | {bound['count']} of {bound['of']} |"
        )
    return "\n".join(lines) + "\n"


def write_explain_reports(explained: list[dict], folder: Path) -> dict[str, Path]:
    from ..io import write_text_atomic

    table = cell_table(explained)
    paths = {"json": folder / "explain.json", "markdown": folder / "explain.md"}
    write_json_atomic(paths["json"], {"cells": table, "runs": explained})
    write_text_atomic(
        paths["markdown"],
        "# What would have fixed the failed rollouts\n\n"
        "Each failed rollout of the final evaluations replayed with one part swapped for its oracle "
        "(from the step of its first error, and from step 0 for the masks and the binding); a share "
        "is of the cell's failures over its seeds, with a 95 % Wilson interval.\n\n" + markdown(table),
    )
    print(f"explanations of {len(explained)} run(s) -> {paths['markdown']}", file=sys.stderr)
    return paths
