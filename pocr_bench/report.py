"""Comparison tables from result rows: CSV, Markdown and LaTeX (methods x tasks, mean ± s.e.)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd


def _mean_se(values) -> str:
    values = np.asarray(values, dtype=float)
    if len(values) == 0:
        return ""
    se = values.std(ddof=1) / np.sqrt(len(values)) if len(values) > 1 else 0.0
    return f"{100 * values.mean():.1f} ± {100 * se:.1f}"


def results_frame(rows: list[dict]) -> pd.DataFrame:
    records = []
    for r in rows:
        records.append({
            "task": r["task"], "method": r["method"], "seed": r["seed"], "status": r["status"],
            "max_success": r.get("max_success"), "final_success": r.get("final_success"),
            "novel_max_success": r.get("novel_max_success"), "reason": r.get("reason", ""),
            "train_eval_s": (r.get("timings") or {}).get("train_eval_s"), "config_hash": r["config_hash"],
        })
    return pd.DataFrame.from_records(records)


def success_table(frame: pd.DataFrame, column: str = "max_success") -> pd.DataFrame:
    done = frame[frame.status == "done"]
    table = done.groupby(["method", "task"])[column].apply(_mean_se).unstack("task").fillna("")
    skipped = frame[frame.status == "skipped"].drop_duplicates("method")
    for _, row in skipped.iterrows():
        table.loc[row.method, :] = "skipped — " + row.reason.split(" (")[0]
    return table


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    staging.write_text(text)
    os.replace(staging, path)


def write_reports(rows: list[dict], directory: str | os.PathLike, title: str) -> dict[str, Path]:
    directory = Path(directory)
    frame = results_frame(rows)
    table = success_table(frame)
    paths = {"csv": directory / "results.csv", "markdown": directory / "results.md", "latex": directory / "results.tex", "rows": directory / "rows.json"}
    _write(paths["csv"], frame.to_csv(index=False))
    text = [f"# {title}", "", "Success rate (%) of the maximum each seed reaches during training, mean ± s.e. over seeds.", "", table.to_markdown()]
    if frame.novel_max_success.notna().any():
        done = frame[(frame.status == "done") & frame.novel_max_success.notna()]
        pairs = done.groupby("method").agg(in_distribution=("max_success", _mean_se), novel_distractors=("novel_max_success", _mean_se))
        text += ["", "## pick_up_cup: in distribution vs unseen carrot and banana distractors", "", pairs.to_markdown()]
    _write(paths["markdown"], "\n".join(text) + "\n")
    _write(paths["latex"], table.to_latex(escape=True))
    _write(paths["rows"], json.dumps(rows, indent=1, default=float) + "\n")
    return paths
