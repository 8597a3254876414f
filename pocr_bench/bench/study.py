"""A study put together: the sweep's rows, then the binding checks of the segmenters it used,
the sensitivity runs beside it, the explanations made of it, and its tables.

``pocr-bench run`` is this module behind a command line (``pocr_bench/cli/study.py``); a script
can call :func:`run_study` with the same effect.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import UsageError
from ..io import read_json
from .claims import setting_label
from .explain import read_explanations, seed_explanations
from .presets import Preset
from .report import write_reports
from .rows import ResultRow, manifest_of, row_problem, seed_rows, segmenters_used
from .segcheck import run_folder_checks
from .sweep import job_hashes, run_sweep


def run_study(
    preset: Preset,
    title: str,
    out: Path,
    *,
    workers: int,
    weights_dir=None,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
    rerun_episodes: int = 0,
    report_only: bool = False,
    rows_from: Path | None = None,
    sensitivity: list[str] = (),
    report_dir: Path | None = None,
) -> tuple[list[dict], dict]:
    """The sweep of ``preset`` in ``out`` and its tables: (every row, the tables' paths)."""
    # Rows but no manifest: they were copied in, or the folder was damaged (no rows: said below).
    if report_only and not (out / "manifest.json").is_file() and any((out / "rows").glob("*.json")):
        raise UsageError(
            f"{out} has no manifest.json: no sweep has run in it yet; run it without --report-only first"
        )
    if rows_from:
        seeded = seed_rows(preset, out, Path(rows_from))
        print(f"{seeded} finished row(s) of this sweep taken from {rows_from}", file=sys.stderr)
        explanations = seed_explanations(out, Path(rows_from))
        if explanations:
            print(f"{explanations} explanation(s) of them taken from beside it", file=sys.stderr)
    rows = run_sweep(
        preset,
        out,
        workers,
        weights_dir,
        progress=progress,
        executor=executor,
        address=address,
        rerun_episodes=rerun_episodes,
        report_only=report_only,
    )
    # This sweep's own view of the folder's manifest: the folder may be shared with other presets.
    manifest = manifest_of(out / "manifest.json", preset, job_hashes(preset), rows)
    binding = run_folder_checks(out, segmenters_used(rows), weights_dir, preset.config.compute.threads)
    explained = read_explanations(out, rows)
    paths = write_reports(
        rows,
        report_dir or out / "reports",
        title,
        manifest,
        binding,
        sensitivity_rows(list(sensitivity), rows),
        explained,
    )
    return rows, paths


def _sensitivity_row(path) -> dict:
    """A row of another run folder, checked as a row from elsewhere."""

    try:
        row = read_json(path)
    except (OSError, ValueError) as error:
        raise UsageError(
            f"--sensitivity: {path} cannot be read ({error}): run that folder's sweep again"
        ) from None
    problem = row_problem(row)
    if problem:
        raise UsageError(f"--sensitivity: {path} {problem}: run that folder's sweep again")
    return row


def sensitivity_rows(folders: list[str], rows: list[ResultRow]) -> dict[str, list[dict]]:
    """The finished rows of each ``--sensitivity`` folder, by what sets its configuration apart
    from this run's; a folder whose rows were run under several configurations is refused."""
    out = {}
    done = [r for r in rows if r.get("status") == "done"]
    for folder in folders:
        found = [_sensitivity_row(p) for p in sorted((Path(folder) / "rows").glob("*.json"))]
        found = [r for r in found if r.get("status") == "done"]
        configs = {json.dumps(r.get("config"), sort_keys=True) for r in found}
        if not found or not done:
            raise UsageError(f"--sensitivity {folder}: no finished rows to compare (here or there)")
        if len(configs) > 1:
            raise UsageError(
                f"--sensitivity {folder}: its rows were run under {len(configs)} configurations; "
                "give each setting its own folder"
            )
        out[setting_label(found, done)] = found
    return out
