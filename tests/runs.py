"""Starting the command line, and its smoke runs, from tests; reading their rows."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from pocr_bench.bench.loopback import why_unavailable
from pocr_bench.bench.rows import ResultRow
from pocr_bench.viz.curves import CURVES_FOLDER


def cli_command(*args) -> list[str]:
    """``pocr-bench ARGS`` as this interpreter runs it."""
    return [sys.executable, "-m", "pocr_bench.cli", *args]


def run_cli(*args, env=None) -> subprocess.CompletedProcess:
    """``pocr-bench ARGS`` run to its end, its output captured."""
    return subprocess.run(cli_command(*args), capture_output=True, text=True, timeout=120, env=env)


def smoke_command(out, *extra) -> list[str]:
    return cli_command(
        "run",
        "--preset",
        "smoke",
        "--out",
        str(out),
        "--no-progress",
        *extra,
    )


def run_smoke(out, *extra, timeout=600) -> subprocess.CompletedProcess:
    """A `run --preset smoke` to its end."""
    return subprocess.run(smoke_command(out, *extra), capture_output=True, text=True, timeout=timeout)


def start_smoke_run(out, *extra) -> subprocess.Popen:
    """A `run --preset smoke` in the background, its stderr kept for the test to read."""
    return subprocess.Popen(
        smoke_command(out, *extra), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )


def needs_a_private_ray_cluster():
    """Skip, saying why, where Ray is missing or the machine refuses the loopback-only namespace
    a private cluster runs in."""
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'pocr-bench[ray]'")
    reason = why_unavailable()
    if reason:
        pytest.skip(f"a private Ray cluster needs a loopback-only namespace: {reason}")


def curves_of(out) -> dict[str, dict]:
    """A run folder's training curves as TensorBoard's own reader sees them: run name ->
    {"files": event files, tag: [(step, value), ...]}."""
    curves = {}
    for folder in sorted(p for p in (Path(out) / CURVES_FOLDER).glob("*") if p.is_dir()):
        events = EventAccumulator(str(folder)).Reload()
        curves[folder.name] = {"files": len(list(folder.glob("events.out.tfevents.*")))} | {
            tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
        }
    return curves


# What two runs of the same job must agree on, field for field.
RESULT_FIELDS = (
    "status",
    "max_success",
    "final_success",
    "final_rollouts",
    "novel_final_rollouts",
    "final_loss",
    "curve",
    "config_hash",
    "frames",
)


def rows_of(out) -> dict:
    """A run folder's rows by (task, method, seed, demos): the fields two runs must share. Every
    key a row has is in the rows' schema (pocr_bench.bench.rows.ResultRow)."""
    rows = [json.loads(p.read_text()) for p in (out / "rows").glob("*.json")]
    for row in rows:
        unknown = set(row) - set(ResultRow.__annotations__)
        assert not unknown, f"row keys outside ResultRow's schema: {sorted(unknown)}"
    return {
        (r["task"], r["method"], r["seed"], r["demos"]): {k: r.get(k) for k in RESULT_FIELDS} for r in rows
    }


def committed_row(**changes) -> dict:
    """The committed default run's first row, with ``changes``."""
    rows = json.loads((Path(__file__).parent.parent / "reports" / "default" / "rows.json").read_text())
    return next(row for row in rows if row["status"] == "done") | changes
