"""A run's identity and its rows: the configuration hash, where a run's row lives, whether a row
is a finished run of this code, rows seeded from a report, and the sweep's manifest."""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
import time
import typing
from dataclasses import asdict
from pathlib import Path

from ..config import RunConfig, hashed_dict
from ..demos import keyframes
from ..errors import UsageError
from ..io import package_versions, read_json, write_json_atomic
from ..registry import POLICIES
from ..task.spec import generalisation_variant, load_task, resolve_task_path, task_dict, tasks_dir
from ..what import weights
from .methods import Method, get_method, plugins_of
from .presets import Job, Preset, jobs_of, preset_key


def config_hash(config: RunConfig, job: Job) -> str:
    """What a run's result depends on: the whole configuration tree, the job, the method, the
    task as its files define it (with its generalisation variant) and the keyframe rule. The
    lists of jobs are left out, so adding a method or a seed redoes no finished run."""
    method = get_method(job.method)
    plugins = plugins_of(method)
    revision = POLICIES.get(method.policy).info.get("revision", 1)
    text = json.dumps(
        {
            "config": hashed_dict(config),
            "job": asdict(job),
            "method": asdict(method),
            "task": task_definition(job.task),
            "keyframe_rule": keyframes.KEYFRAME_RULE,
            **({"plugins": plugins} if plugins else {}),  # named only when there are, so built-in hashes stay
            # A policy whose code changed its results since its first version (registered with
            # ``revision``) redoes its runs, and only those.
            **({"policy_revision": revision} if revision > 1 else {}),
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def task_definition(task: str) -> str:
    """The task and its generalisation variant as parsed (inherited fields included), so an edit
    of a task file changes the hash of every run of the task, and a reformatting changes none."""
    files = sorted({*tasks_dir().glob("*.toml"), resolve_task_path(task)})
    key = (task, tuple((str(f), hashlib.sha256(f.read_bytes()).hexdigest()) for f in files))
    if key not in _TASK_DEFINITIONS:  # parsing a task builds its assets: once per process
        _TASK_DEFINITIONS[key] = _parsed_task_definition(task)
    return _TASK_DEFINITIONS[key]


_TASK_DEFINITIONS: dict[tuple, str] = {}


def _parsed_task_definition(task: str) -> str:
    variant = generalisation_variant(task_label(task))
    specs = [task_dict(name) for name in [task] + ([variant] if variant else [])]
    return json.dumps(specs, sort_keys=True, default=str)


def git_commit() -> str:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                cwd=Path(__file__).parent,
                timeout=10,
            ).stdout.strip()
            or "unknown"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def task_label(task: str) -> str:
    """The task's name, for file names inside the run folder (``task`` may be a path to a file)."""
    return task if os.sep not in task and not task.endswith(".toml") else load_task(task).name


def row_path(out: Path, job: Job) -> Path:
    return (
        out
        / "rows"
        / f"{task_label(job.task)}__{job.method.replace('/', '_')}__seed{job.seed}__demos{job.demos}.json"
    )


def checkpoint_digests(method: Method, weights_dir=None) -> dict[str, dict[str, str]]:
    """sha256 of every checkpoint file the method uses (the embedded EfficientNet included)."""
    names = [
        *method.weights(),
        *([method.encoder.weights] if method.encoder is not None and method.encoder.weights else []),
        *(["effnet"] if method.kind.has_slots else []),  # slots: the dense descriptors' network
    ]
    return {name: weights.checkpoint_digests(name, weights_dir) for name in dict.fromkeys(names)}


def missing_weights(method: Method, weights_dir=None) -> list[str]:
    missing = []
    for name in method.weights():
        entry = weights.get(name)
        for file in entry.files:
            path = weights.file_path(entry, file, weights_dir)
            if (
                file.required and not path.is_file()
            ):  # an optional side file (LIV's config.yaml) is not needed
                missing.append(f"{path} ({weights.how_to_get(name, path)})")
                break
    return missing


def seed_rows(preset: Preset, out: Path, rows_json: Path) -> int:
    """Put the finished rows of a report's ``rows.json`` that this sweep would compute (the same
    job and configuration hash) into ``out/rows``, where the sweep reads them back instead of
    running them; a row already there is kept. The report's record of this sweep's invocations
    comes with them (:func:`_seed_history`). Returns how many rows were put there."""
    try:
        rows = read_json(rows_json)
        if not isinstance(rows, list):
            raise ValueError("not a list of rows")
    except (OSError, ValueError) as e:
        raise UsageError(f"--rows-from {rows_json}: not a report's rows.json ({e})") from None
    wanted = {
        (j.task, j.method, j.seed, j.demos): (j, config_hash(preset.config, j)) for j in jobs_of(preset)
    }
    for index, row in enumerate(rows):
        problem = row_problem(row)
        if problem:
            raise UsageError(f"--rows-from {rows_json}: row {index} {problem}: pass a report's rows.json")
    seeded = 0
    for row in rows:
        key = (row.get("task"), row.get("method"), row.get("seed"), row.get("demos"))
        if key not in wanted or row.get("status") != "done" or row.get("config_hash") != wanted[key][1]:
            continue
        path = row_path(out, wanted[key][0])
        if not path.exists():
            write_json_atomic(path, row)
            seeded += 1
    _seed_history(preset, out, rows_json.parent / "manifest.json")
    return seeded


def records_beside_report(path: Path, field: str, name: str) -> list[dict] | None:
    """The records under ``field`` of a file that a report keeps beside its rows (``name``: which
    file it is), or None where there is none; one that is not a report's is refused, naming it."""
    if not path.is_file():
        return None
    try:
        records = read_json(path).get(field)
        if not isinstance(records, list) or not all(isinstance(r, dict) for r in records):
            raise ValueError(f"its {field} are not a list of records")
    except (OSError, ValueError, AttributeError) as e:
        raise UsageError(
            f"--rows-from: {path} is not a report's {name} ({e}); move it aside or pass a rows.json "
            "without one beside it"
        ) from None
    return records


def _seed_history(preset: Preset, out: Path, report_manifest: Path) -> None:
    """Carry the invocations that the report's manifest (beside its rows) recorded into the
    folder's manifest, so that a sweep continued in a new folder, on another machine say, keeps
    the wall time of the runs it took over. The sweep's own report gives back its folder's whole
    history, the other presets that ran there included (each keeps its own sum: manifest_of);
    another preset's report gives only this preset's invocations, as its other runs are not this
    sweep's and did not run in its folder."""
    recorded = records_beside_report(report_manifest, "invocations", "manifest")
    if recorded is None:
        return
    key = preset_key(preset)
    folder_of_this_sweep = read_json(report_manifest).get("preset_key") == key
    carried_over = [
        i
        for i in recorded
        if isinstance(i.get("id"), str) and (folder_of_this_sweep or i.get("preset_key") == key)
    ]
    path = out / "manifest.json"
    history = _manifest_history(path)
    known = {i.get("id") for i in history}
    carried = [i for i in carried_over if i["id"] not in known]
    if carried:
        manifest = read_json(path) if path.is_file() else {}
        # In the order they ran: the manifest lists a folder's invocations by their start.
        manifest["invocations"] = sorted(history + carried, key=lambda i: str(i.get("started") or ""))
        write_json_atomic(path, manifest)


class ResultRow(typing.TypedDict, total=False):
    """One run's result, as written to ``rows/<run>.json`` and ``rows.json``: the schema every
    reader goes by. A TypedDict rather than a class, as rows go to and from JSON, from other
    machines too (:func:`row_problem` checks one read from elsewhere). Built in one place,
    :func:`pocr_bench.bench.run.run_one` (its header, then its outcome)."""

    # What the run is and what made it
    task: str
    method: str
    seed: int  # training seed
    demos: int  # demos trained on
    config: dict  # the whole RunConfig, as RunConfig.to_dict() gives it
    config_hash: str  # config_hash(config, job): what decides whether the run is done already
    versions: dict  # package versions, torch's CPU kernels, plugins' versions
    commit: str  # the package's git commit
    checkpoints: dict  # official checkpoint name -> its file's digest
    status: str  # one of ROW_STATUSES
    reason: str  # why a run was skipped or failed
    # Its outcome (status "done")
    curve: list  # [step, success rate] at each evaluation
    max_success: float  # the curve's best (the paper's protocol)
    final_success: float  # the last evaluation's success rate (the tables')
    final_rollouts: list  # the last evaluation's outcome per rollout (1 / 0), in evaluation-seed order
    first_keyframe_error_m: float  # the first predicted keyframe against the expert's, mean over rollouts
    final_loss: float  # mean training loss of the last 20 steps
    timings: dict  # stage -> seconds (demos_s, encode_s, train_eval_s)
    frames: int  # training frames
    recordings: list  # rerun recordings of the final evaluation's first rollouts
    attribution: dict  # a slot method's failed rollouts by cause
    # The same on the task's generalisation variant (unseen distractors), where it has one
    novel_task: str
    novel_curve: list
    novel_max_success: float
    novel_final_success: float
    novel_final_rollouts: list
    novel_attribution: dict


# What the tables read of a finished row (a row without them is no finished run).
FINISHED_FIELDS = (
    "task",
    "method",
    "seed",
    "demos",
    "config_hash",
    "status",
    "final_success",
    "max_success",
    "final_rollouts",
    "curve",
)


# done: trained and evaluated; skipped: its weights are missing; failed: a plugin's part raised.
ROW_STATUSES = ("done", "skipped", "failed")


def row_problem(row) -> str | None:
    """What keeps ``row`` from being a result row, or None. A row may come from elsewhere
    (``--rows-from``, a copied run folder): every field the tables read is checked for its type,
    and the rates against the rollouts they claim to count."""
    if not isinstance(row, dict):
        return "is not a JSON object"
    if row.get("status") not in ROW_STATUSES:
        return f"has status {str(row.get('status'))[:20]!r}, not one of {', '.join(ROW_STATUSES)}"
    needed = FINISHED_FIELDS if row["status"] == "done" else ("status",)  # skipped or failed: why
    missing = [key for key in needed if key not in row]
    if missing:
        return f"lacks {', '.join(missing)}"
    if row["status"] != "done":
        return None
    for key in ("task", "method", "config_hash"):
        if not isinstance(row[key], str):
            return f"has a {key} that is not text"
    for key in ("seed", "demos"):
        if not _is_count(row[key]):
            return f"has a {key} that is not a whole number"
    config = row.get("config")
    evaluation = config.get("evaluation") if isinstance(config, dict) else None
    episodes = evaluation.get("final_episodes") if isinstance(evaluation, dict) else None
    for prefix in ("", "novel_"):
        if prefix and f"{prefix}final_rollouts" not in row:
            continue
        problem = _rollouts_problem(row, prefix, episodes)
        if problem:
            return problem
    curve = row["curve"]
    if not isinstance(curve, list) or not all(
        isinstance(point, list) and len(point) == 2 and _is_count(point[0]) and _is_rate(point[1])
        for point in curve
    ):
        return "has a curve that is not a list of [step, success rate] pairs"
    if not _is_rate(row["max_success"]) or any(point[1] > row["max_success"] + 1e-9 for point in curve):
        return "has a max_success that is not a rate at least its curve's"
    return None


def _rollouts_problem(row: ResultRow, prefix: str, episodes) -> str | None:
    rollouts, success = row.get(f"{prefix}final_rollouts"), row.get(f"{prefix}final_success")
    if not (
        isinstance(rollouts, list) and rollouts and all(isinstance(r, int) and r in (0, 1) for r in rollouts)
    ):
        return f"has {prefix}final_rollouts that are not a list of 0s and 1s"
    if _is_count(episodes) and len(rollouts) != episodes:
        return f"holds {len(rollouts)} {prefix}final rollouts where its configuration has {episodes}"
    if not _is_rate(success) or abs(success - sum(rollouts) / len(rollouts)) > 1e-9:
        return f"has a {prefix}final_success that is not the share of its final rollouts that succeeded"
    return None


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _is_rate(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and 0.0 <= value <= 1.0


def finished_row(path: Path, expected_hash: str, method: Method, weights_dir=None) -> dict | None:
    """The row at ``path`` if it is a finished run of this configuration; None when it must be
    (re)done: missing, damaged (with a warning), of another configuration, or skipped for a
    reason that no longer holds (the weights have appeared)."""
    if not path.is_file():
        return None
    try:
        row = read_json(path)
        problem = row_problem(row)
        if problem:
            raise ValueError(f"it {problem}")
    except (OSError, ValueError) as e:
        print(f"pocr-bench: warning: {path} is damaged ({e}); the run is redone", file=sys.stderr)
        return None
    if row.get("config_hash") != expected_hash:
        return None
    if row.get("status") == "skipped" and not missing_weights(method, weights_dir):
        return None
    if row.get("status") == "failed":
        return None  # a plugin's part failed in it: tried again (the plugin may have been mended)
    if row.get("status") == "done" and (changed := changed_checkpoint(row, method, weights_dir)):
        print(f"pocr-bench: {path} was made with another {changed}; the run is redone", file=sys.stderr)
        return None
    return row


def changed_checkpoint(row: ResultRow, method: Method, weights_dir=None) -> str | None:
    """Which checkpoint file of the row differs from the one ``weights_dir`` holds now (its name
    and both digests), or None. A file the row names that is absent now cannot be compared, and
    leaves the row as it is: it says what it was made with."""
    recorded = row.get("checkpoints") or {}
    for name, files in checkpoint_digests(method, weights_dir).items():
        for relpath, digest in files.items():
            before = (recorded.get(name) or {}).get(relpath)
            if before is not None and before != digest:
                return f"{name} checkpoint {relpath} (sha256 {before[:12]}…, now {digest[:12]}…)"
    return None


def write_manifest(path: Path, preset: Preset, hashes: dict, rows: list[ResultRow], invocation: dict) -> None:
    """The sweep's manifest (:func:`manifest_of`), with this invocation, by its id, in its
    latest state."""
    write_json_atomic(path, manifest_of(path, preset, hashes, rows, invocation))


def manifest_of(
    path: Path, preset: Preset, hashes: dict, rows: list[ResultRow], invocation: dict | None = None
) -> dict:
    """A sweep's manifest: its configuration, every job's hash, the finished rows' stages and
    checkpoints, every invocation in the folder so far (``path``'s, and ``invocation``) and the
    wall time summed over this sweep's own. Presets that share a folder (and so its runs) each
    keep their wall time: an invocation counts for the sweep whose ``preset_key`` it has (one
    recorded before the keys, for every sweep)."""
    stages: dict[str, float] = {}
    for row in rows:
        for stage, seconds in (row.get("timings") or {}).items():
            stages[stage] = round(stages.get(stage, 0.0) + seconds, 1)
    history = _manifest_history(path)
    if invocation is not None:
        history = [i for i in history if i.get("id") != invocation["id"]] + [invocation]
    key = preset_key(preset)
    own = [i for i in history if i.get("preset_key", key) == key]
    return {
        "preset": asdict(preset),
        "preset_key": key,
        "config": preset.config.to_dict(),
        "config_digest": preset.config.digest(),
        "config_hashes": {row_path(path.parent, job).stem: digest for job, digest in hashes.items()},
        "versions": package_versions(),
        "runs": len(rows),
        "stage_s_summed_over_runs": stages,
        # The sweep's wall time: its invocations' (one that was stopped counts up to its last run).
        "sweep_s_summed_over_invocations": round(sum(i.get("sweep_s") or 0.0 for i in own), 1),
        "checkpoints": {
            name: files for row in rows for name, files in (row.get("checkpoints") or {}).items()
        },
        "hardware": {
            "machine": platform.machine(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
        },
        "invocations": history,
    }


def segmenters_used(rows: list[ResultRow]) -> list[tuple[str, str, bool | None]]:
    """(task, segmenter, screening: None for the segmenter's default) of every finished slot run
    whose masks are not the simulator's."""
    return sorted(
        {
            (task_label(r["task"]), get_method(r["method"]).where, get_method(r["method"]).screening)
            for r in rows
            if r.get("status") == "done"
            and get_method(r["method"]).kind.has_slots
            and not get_method(r["method"]).reads_ground_truth
        },
        key=lambda check: (*check[:2], check[2] is not None, bool(check[2])),  # the default first
    )


def _manifest_history(path: Path) -> list[dict]:
    """The invocations a previous manifest recorded; a damaged one is set aside (with a warning)
    and the history starts again."""
    if not path.is_file():
        return []
    try:
        history = read_json(path).get("invocations", [])
        if not isinstance(history, list):
            raise ValueError("its invocations are not a list")
        return history
    except (OSError, ValueError, AttributeError) as e:
        aside = path.with_name(f"{path.name}.damaged-{int(time.time())}")
        os.replace(path, aside)
        print(
            f"pocr-bench: warning: {path} was damaged ({e}); set aside as {aside.name} and rebuilt",
            file=sys.stderr,
        )
        return []
