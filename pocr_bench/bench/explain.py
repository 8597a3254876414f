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

import sys
from pathlib import Path

from scipy.stats import binomtest
from tqdm import tqdm

from .. import make_env
from ..errors import UsageError
from ..io import read_json, write_json_atomic, write_text_atomic
from ..learn.attribution import KINDS
from ..learn.replay import SWAPS, WHERE_SWAPS, parting_step, replay, rerun_original
from .methods import get_method
from .presets import Job, Preset, jobs_of
from .rows import ResultRow, config_hash, records_beside_report, row_path, row_problem
from .run import keyframe_budget, training_inputs, use_threads, with_keyframe_budget
from .stats import pooled_share_interval

FIXES = (*SWAPS, "none", "more_than_one")
ALL_TASKS = "all tasks"


def finished_rows(preset: Preset, out: Path) -> list[tuple[Job, dict]]:
    """The run folder's finished rows of ``preset``'s jobs; a row whose hash this code does not
    give is refused (it was made by other code or settings, and its policy cannot be retrained)."""
    found = []
    for job in jobs_of(preset):
        path = row_path(out, job)
        if not path.is_file():
            continue
        try:
            row = read_json(path)
        except (OSError, ValueError) as error:
            raise UsageError(f"{path} cannot be read ({error}): run the sweep again to redo it") from None
        if not isinstance(row, dict) or row.get("status") != "done":
            continue  # skipped, or damaged: `run` redoes it, and nothing of it can be explained
        if row.get("config_hash") != config_hash(preset.config, job):
            raise UsageError(
                f"{path} was made by other code or settings (its hash {row.get('config_hash')} is not "
                f"{config_hash(preset.config, job)}): explain it with the code and --preset that made it"
            )
        problem = row_problem(row)
        if problem:
            raise UsageError(f"{path} {problem}: run the sweep again to redo it (`pocr-bench run`)")
        found.append((job, row))
    if not found:
        raise UsageError(f"{out} holds no finished rows of this preset: run it first (`pocr-bench run`)")
    return found


class _Replaying:
    """A finished run's policy trained again, its env and observer, and its final evaluation
    rolled out again and checked against the row: what every replay of the run starts from."""

    def __init__(self, preset: Preset, job: Job, row: ResultRow, out: Path, weights_dir=None):
        # start-up: torch loads only to replay (the tables read explanations)
        from ..learn.evaluate import evaluate, evaluation_seeds  # noqa: PLC0415

        method = get_method(job.method)
        config = preset.config
        use_threads(config.compute.threads)  # as the run did: its sums, so its policy
        inputs = training_inputs(preset, job, method, out, weights_dir)
        self.observer, demos = inputs.observer, inputs.demos
        self.policy, _ = inputs.frames.train(method, config, job.seed)
        self.env = make_env(
            with_keyframe_budget(job.task, keyframe_budget(demos[: job.demos])),
            image_size=config.data.image_size,
        )
        try:
            self.seeds = evaluation_seeds(config.evaluation.final_episodes)
            self.original = evaluate([self.env], self.policy, self.observer, self.seeds)
        except BaseException:
            self.env.close()
            raise
        replayed = [int(success) for success in self.original.successes]
        if replayed != row["final_rollouts"]:
            self.env.close()
            differing = sum(a != b for a, b in zip(replayed, row["final_rollouts"]))
            raise UsageError(
                f"{row_path(out, job).name}: its final evaluation replayed ends otherwise in {differing} of "
                f"{len(replayed)} rollouts (success {self.original.success_rate:.3f}, the row's "
                f"{row['final_success']:.3f}): the policy was not reproduced (another machine's sums?); "
                "explain runs on the machine that made them"
            )

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.env.close()

    @property
    def swaps(self) -> tuple[str, ...]:
        return swaps_of(self.observer)

    def failures(self) -> list[dict]:
        return replay_failures(self.env, self.policy, self.observer, self.seeds, self.original)

    def record(self, failure: dict, path: Path) -> Path:
        return record_failure(self.env, self.policy, self.observer, failure, path)


def swaps_of(observer) -> tuple[str, ...]:
    """The swaps that apply to a method: a method without slots has no masks or binding."""
    return SWAPS if observer.method.kind.has_slots else ("expert_keyframe",)


def replay_failures(env, policy, observer, seeds: list[int], original) -> list[dict]:
    """Every failed rollout of ``original`` (the evaluation of ``seeds``) replayed with each swap
    that applies, from the step of its first error and (the where swaps) from step 0."""
    swaps = swaps_of(observer)
    labels = iter(original.attributions)
    failures = []
    for seed, success in zip(seeds, original.successes):
        if success:
            continue
        label = next(labels) if "gt_masks" in swaps else None
        first = label.step if label is not None and label.step is not None else 0
        starts = {(swap, first) for swap in swaps}
        starts |= {(swap, 0) for swap in WHERE_SWAPS if swap in swaps}
        replays = [replay(env, policy, observer, seed, *start) for start in sorted(starts)]
        failures.append(
            {
                "seed": seed,
                "label": label.kind if label is not None else None,
                "label_step": label.step if label is not None else None,
                "replays": [
                    {"swap": r.swap, "start": r.start, "made": r.made, "success": r.success} for r in replays
                ],
                "fixed_by": sorted({r.swap for r in replays if r.made and r.success}),
            }
        )
    return failures


def record_failure(env, policy, observer, failure: dict, path: Path) -> Path:
    """A failure of :func:`replay_failures` and one replay per swap as a replay recording
    (:class:`~pocr_bench.viz.recorders.ReplayRecorder`): the replay that fixed it where one did,
    else the one from the earliest step. Replays are deterministic, so each recorded outcome must
    be the explained one."""
    # start-up: torch and rerun load only to replay (the tables read explanations)
    from ..learn.evaluate import SlotTruth  # noqa: PLC0415
    from ..viz.recorders import ReplayRecorder  # noqa: PLC0415

    swaps = swaps_of(observer)
    truth = SlotTruth.of(env, observer) if "gt_masks" in swaps else None
    num_slots, slot_objects = (truth.num_slots, truth.slot_objects) if truth else (0, None)
    seed = failure["seed"]
    with ReplayRecorder(path, env.objects, num_slots, slot_objects) as recording:
        _, original = rerun_original(env, policy, observer, seed, recording.original())
        for swap in swaps:
            chosen = _recorded_replay(failure["replays"], swap)
            branch = recording.branch(swap, chosen["start"])
            replayed = replay(env, policy, observer, seed, swap, chosen["start"], branch)
            if replayed.success != chosen["success"]:
                raise RuntimeError(
                    f"the {swap} replay of seed {seed} from step {chosen['start']} ended otherwise when "
                    "recorded: replays are not deterministic here"
                )
            parted = parting_step(original, replayed.actions)
            recording.parting(branch, swap, chosen["start"], parted, replayed.success)
    return path


def _recorded_replay(replays: list[dict], swap: str) -> dict:
    mine = sorted((r for r in replays if r["swap"] == swap), key=lambda r: r["start"])
    return next((r for r in mine if r["made"] and r["success"]), mine[0])


def explain_run(preset: Preset, job: Job, row: ResultRow, out: Path, weights_dir=None) -> dict:
    """One run's failures, each replayed with every swap that applies."""
    with _Replaying(preset, job, row, out, weights_dir) as replaying:
        return _explanation(job, row, replaying.swaps, replaying.failures())


def _explanation(job: Job, row: ResultRow, swaps: tuple[str, ...], failures: list[dict]) -> dict:
    return {
        "task": job.task,
        "method": job.method,
        "seed": job.seed,
        "config_hash": row["config_hash"],
        "final_success": row["final_success"],
        "swaps": list(swaps),
        "note": None if "gt_masks" in swaps else "no slots: only the expert's keyframe can be swapped",
        "failures": failures,
    }


def recording_paths(out: Path, job: Job, explanation: dict, count: int) -> list[Path]:
    """Where the replay recordings of a run's first ``count`` failures go."""
    folder = out / "rerun" / "explain" / row_path(out, job).stem
    return [folder / f"{job.task}-seed{f['seed']}.rrd" for f in explanation["failures"][:count]]


def explain(
    preset: Preset,
    out: Path,
    weights_dir=None,
    progress: bool = True,
    rerun_episodes: int = 0,
    report_only: bool = False,
) -> list[dict]:
    """Every finished run's explanation, resuming from those already written; with
    ``rerun_episodes``, its first failures' replays recorded too (:func:`recording_paths`).
    ``report_only``: replay nothing, return the explanations written so far (of an ``explain``
    still under way, or stopped early)."""
    rows = finished_rows(preset, out)
    if report_only:
        return _explained_only(out, rows)
    explained, read_back, recorded = [], 0, 0
    for job, row in tqdm(rows, desc="explain", unit="run", disable=not progress):
        path = explanation_path(out, job)
        previous = _previous(path, row)
        missing = [] if previous is None else recording_paths(out, job, previous, rerun_episodes)
        missing = [p for p in missing if not p.is_file()]
        if previous is not None and not missing:
            explained.append(previous)
            read_back += 1
            continue
        with _Replaying(preset, job, row, out, weights_dir) as replaying:
            result = previous or _explanation(job, row, replaying.swaps, replaying.failures())
            if previous is None:
                write_json_atomic(path, result)
            read_back += previous is not None
            for failure, recording in zip(
                result["failures"], recording_paths(out, job, result, rerun_episodes)
            ):
                if not recording.is_file():
                    replaying.record(failure, recording)
                    recorded += 1
        explained.append(result)
    print(
        f"explain: {len(rows) - read_back} run(s) replayed, {read_back} read back, "
        f"{recorded} replay recording(s) written",
        file=sys.stderr,
    )
    return explained


def explanation_path(out: Path, job: Job) -> Path:
    return out / "explain" / f"{row_path(out, job).stem}.json"


def _previous(path: Path, row: ResultRow) -> dict | None:
    """The explanation at ``path`` (:func:`explanation_path`), if it is one of this row's hash; a
    damaged one is left out with a warning (``explain`` redoes it)."""
    if not path.is_file():
        return None
    try:
        previous = read_json(path)
        problem = explanation_problem(previous, row)
        if problem:
            raise ValueError(f"it {problem}")
    except (OSError, ValueError) as error:
        print(
            f"pocr-bench: warning: {path} is damaged ({error}); left out until `pocr-bench explain` redoes it",
            file=sys.stderr,
        )
        return None
    return previous if previous.get("config_hash") == row["config_hash"] else None


def seed_explanations(out: Path, rows_json: Path) -> int:
    """Put the explanations of the report whose rows ``--rows-from`` took (its ``explain.json``,
    beside them) where the tables read them, for each row now in ``out`` of the same hash, so
    that a sweep continued in a new folder keeps its explained failures. One already there is
    kept. Returns how many were put there."""
    path = rows_json.parent / "explain.json"
    explained = records_beside_report(path, "runs", "explain.json")
    if explained is None:
        return 0
    demos = {(r["task"], r["method"], r["seed"], r["config_hash"]): r["demos"] for r in read_json(rows_json)}
    seeded = 0
    for entry in explained:
        key = (entry.get("task"), entry.get("method"), entry.get("seed"), entry.get("config_hash"))
        if key not in demos:
            continue
        job = Job(*key[:3], demos[key])
        target = explanation_path(out, job)
        row_file = row_path(out, job)
        if target.exists() or not row_file.is_file():
            continue
        row = read_json(row_file)
        if row.get("config_hash") != entry["config_hash"]:
            continue
        problem = explanation_problem(entry, row)
        if problem:
            raise UsageError(f"--rows-from: {path}: the explanation of {job} {problem}")
        write_json_atomic(target, entry)
        seeded += 1
    return seeded


def explanation_problem(explanation, row: ResultRow) -> str | None:
    """What keeps ``explanation`` (from a run folder that may come from elsewhere) from being an
    explanation of ``row`` that the tables can read, or None."""
    if not isinstance(explanation, dict):
        return "is not a JSON object"
    for key in ("task", "method"):
        if explanation.get(key) != row.get(key):
            return f"names {key} {repr(explanation.get(key))[:40]}, not its row's"
    failures = explanation.get("failures")
    if not isinstance(failures, list):
        return "has no list of failures"
    for failure in failures:
        if not (
            isinstance(failure, dict)
            and isinstance(failure.get("seed"), int)
            and (failure.get("label") is None or failure.get("label") in KINDS)
            and isinstance(failure.get("fixed_by"), list)
            and all(swap in SWAPS for swap in failure["fixed_by"])
            and isinstance(failure.get("replays"), list)
        ):
            return f"holds a failure that is not one explain writes: {str(failure)[:60]}"
    return None


def _explained_only(out: Path, rows: list[tuple[Job, dict]]) -> list[dict]:
    found = [_previous(explanation_path(out, job), row) for job, row in rows]
    explained = [explanation for explanation in found if explanation is not None]
    if not explained:
        raise UsageError(
            f"{out} holds no explanations of these runs yet: run `pocr-bench explain` without --report-only"
        )
    if len(explained) < len(rows):
        print(
            f"pocr-bench: {len(rows) - len(explained)} of {len(rows)} runs are not explained yet; "
            "the tables show the rest",
            file=sys.stderr,
        )
    return explained


def cell_table(explained: list[dict]) -> list[dict]:
    """Per task x method, over its failures (all seeds): the share fixed by each swap, by none, by
    more than one (95 % intervals: :func:`_share`), and how often each first-error label is fixed
    by the swap that names its part."""
    cells: dict[tuple, list] = {}
    for run in explained:
        cells.setdefault((run["task"], run["method"]), []).append(run)
    return [_cell(task, method, runs) for (task, method), runs in sorted(cells.items())]


def method_totals(explained: list[dict]) -> list[dict]:
    """As :func:`cell_table`, one row per method over the failures of all its tasks (task
    ``all tasks``): each failed rollout counts once, so a task with more failures weighs more."""
    runs_of: dict[str, list] = {}
    for run in explained:
        runs_of.setdefault(run["method"], []).append(run)
    return [_cell(ALL_TASKS, method, runs) for method, runs in sorted(runs_of.items())]


def _cell(task: str, method: str, runs: list[dict]) -> dict:
    failures = [failure for run in runs for failure in run["failures"]]
    entry = {"task": task, "method": method, "failures": len(failures)}
    for fix in FIXES:
        entry[fix] = _share(runs, fix)
    for label, swap in (("segmentation_miss", "gt_masks"), ("binding_error", "gt_binding")):
        labelled = [f for f in failures if f["label"] == label]
        agreeing = sum(swap in f["fixed_by"] for f in labelled)
        entry[f"{label}_fixed_by_{swap}"] = {"count": agreeing, "of": len(labelled)}
    return entry


def _share(runs: list[dict], fix: str) -> dict:
    """The share of the runs' failures that ``fix`` fixes, with two 95 % intervals and their hull
    (``ci95``): Wilson's, each failure a draw of its own, and a bootstrap that resamples each
    task's training seeds, then each drawn seed's failures. The bootstrap adds the seeds' spread;
    Wilson's keeps its width where the bootstrap has none (a share of 0 or 1 resamples to itself)."""
    by_task: dict[str, list[list[bool]]] = {}
    for run in runs:
        by_task.setdefault(run["task"], []).append([_fixed(f, fix) for f in run["failures"]])
    fixed = [hit for seeds in by_task.values() for seed in seeds for hit in seed]
    if not fixed:
        return {"count": 0, "share": None, "ci95": None, "ci95_wilson": None, "ci95_seeds": None}
    count, n = sum(fixed), len(fixed)
    interval = binomtest(count, n).proportion_ci(confidence_level=0.95, method="wilson")
    wilson = (float(interval.low), float(interval.high))
    seeds = pooled_share_interval(by_task)
    hull = (min(wilson[0], seeds[0]), max(wilson[1], seeds[1]))
    return {
        "count": count,
        "share": count / n,
        "ci95": _rounded(hull),
        "ci95_wilson": _rounded(wilson),
        "ci95_seeds": _rounded(seeds),
    }


def _rounded(interval: tuple[float, float]) -> list[float]:
    return [round(float(bound), 4) for bound in interval]


def _fixed(failure: dict, fix: str) -> bool:
    if fix == "none":
        return not failure["fixed_by"]
    if fix == "more_than_one":
        return len(failure["fixed_by"]) > 1
    return fix in failure["fixed_by"]


def _percent(share: dict) -> str:
    """A share of :func:`_share` as '14 % [10, 18]', or '-' where there was no failure to share."""
    if share["share"] is None:
        return "-"
    low, high = share["ci95"]
    return f"{100 * share['share']:.0f} % [{100 * low:.0f}, {100 * high:.0f}]"


def markdown(table: list[dict]) -> str:
    lines = [
        "| task | method | failures | fixed by GT masks | by GT binding | by the expert's keyframe | by none "
        "| by more than one | misses fixed by GT masks | binding errors fixed by GT binding |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in table:
        cell = {fix: _percent(e[fix]) for fix in FIXES}
        miss, bound = e["segmentation_miss_fixed_by_gt_masks"], e["binding_error_fixed_by_gt_binding"]
        lines.append(
            f"| {e['task']} | {e['method']} | {e['failures']} | {cell['gt_masks']} | {cell['gt_binding']} "
            f"| {cell['expert_keyframe']} | {cell['none']} | {cell['more_than_one']} "
            f"| {miss['count']} of {miss['of']} | {bound['count']} of {bound['of']} |"
        )
    return "\n".join(lines) + "\n"


def read_explanations(out: Path, rows: list[ResultRow]) -> list[dict]:
    """The explanations ``explain`` wrote into ``out`` for these finished rows (those of their
    configuration: an explanation of another hash is left out)."""
    found = []
    for row in rows:
        if row.get("status") == "done":
            job = Job(row["task"], row["method"], row["seed"], row["demos"])
            found.append(_previous(explanation_path(out, job), row))
    return [explanation for explanation in found if explanation is not None]


def sentence(entry: dict, seeds: int) -> str:
    """One cell of :func:`cell_table` in words: what would have fixed its failures."""
    if not entry["failures"]:
        return f"`{entry['task']}`, `{entry['method']}`: no failure to explain ({seeds} seed(s))."
    share = {fix: _percent(entry[fix]) for fix in FIXES}
    return (
        f"`{entry['task']}`, `{entry['method']}` ({entry['failures']} failed rollout"
        f"{'s' if entry['failures'] != 1 else ''}, {seeds} seed(s)): "
        f"GT masks would have fixed {share['gt_masks']} of them, GT binding {share['gt_binding']}, "
        f"the expert's keyframe at the first error {share['expert_keyframe']}; none of the three "
        f"{share['none']}."
    )


# What a share in the tables is, and what its interval holds.
SHARES = (
    "a share is of the cell's failures over its seeds; its 95 % interval spans two: a Wilson interval, "
    "which counts each failure as a draw of its own, and a two-level bootstrap that resamples the "
    "training seeds within each task (rliable's stratified bootstrap) and then each drawn seed's "
    "failures, so the seeds' spread is in it (each run's failures are in explain.json, both intervals "
    "too); a method's `all tasks` row is over the failures of all its tasks."
)


def tables_markdown(explained: list[dict]) -> str:
    """The per-task cells, then each method's row over all its tasks."""
    return markdown(cell_table(explained) + method_totals(explained))


def write_explain_reports(explained: list[dict], folder: Path) -> dict[str, Path]:
    paths = {"json": folder / "explain.json", "markdown": folder / "explain.md"}
    write_json_atomic(
        paths["json"],
        {"cells": cell_table(explained), "methods": method_totals(explained), "runs": explained},
    )
    write_text_atomic(
        paths["markdown"],
        "# What would have fixed the failed rollouts\n\n"
        "Each failed rollout of the final evaluations replayed with one part swapped for its oracle "
        f"(from the step of its first error, and from step 0 for the masks and the binding); {SHARES}\n\n"
        + tables_markdown(explained),
    )
    print(f"explanations of {len(explained)} run(s) -> {paths['markdown']}", file=sys.stderr)
    return paths
