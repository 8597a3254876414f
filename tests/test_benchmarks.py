"""The benchmarks measure with the CPU kernels the rows are computed with."""

import ast
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"
LOCAL = {path.stem for path in BENCHMARKS.glob("*.py")}


def _top_level_imports(path: Path) -> list[str]:
    names = []
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            names += [alias.name.split(".")[0] for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module != "__future__":
            names.append(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", sorted(BENCHMARKS.glob("*.py")), ids=lambda path: path.name)
def test_a_benchmark_imports_pocr_bench_before_the_libraries_whose_kernels_it_pins(path):
    """numpy picks its loops when it loads: one imported before pocr-bench keeps its own choice
    (AVX-512's on such a machine), and the benchmark would time other kernels than a run's."""
    first_party = [name for name in _top_level_imports(path) if name not in sys.stdlib_module_names]
    assert first_party, f"{path.name} imports no library"
    assert first_party[0] in ("pocr_bench", *LOCAL), (
        f"{path.name} imports {first_party[0]} before pocr_bench (import pocr_bench first)"
    )


def _study_cost(*args):
    command = [sys.executable, str(BENCHMARKS / "study_cost.py"), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


def test_study_cost_sums_the_committed_rows_stages_and_refuses_what_is_not_rows(tmp_path):
    rows = json.loads((BENCHMARKS.parent / "reports/study/rows.json").read_text())
    total = sum(sum(row["timings"].values()) for row in rows if row.get("timings"))
    found = _study_cost(str(BENCHMARKS.parent / "reports/study/rows.json"), "--workers", "2")
    assert found.returncode == 0, found.stderr
    assert f"all stages: {total:.0f} core-s" in found.stdout
    fastest = int(re.search(r"as fast as its fastest seed: (\d+) core-s", found.stdout).group(1))
    assert 0 < fastest < total

    # Another sweep's runs in place of the same jobs': its timings count, the replaced ones not.
    variant = json.loads((BENCHMARKS.parent / "reports/study/sensitivity/1.json").read_text())
    jobs = {(r["task"], r["method"], r["seed"], r["demos"]) for r in variant["rows"]}
    instead = total + sum(
        sum(r["timings"].values()) * (1 if r in variant["rows"] else -1)
        for r in rows + variant["rows"]
        if r.get("timings") and (r["task"], r["method"], r["seed"], r["demos"]) in jobs
    )
    found = _study_cost("--instead", str(BENCHMARKS.parent / "reports/study/sensitivity/1.json"))
    assert found.returncode == 0, found.stderr
    assert f"{len(jobs)} of the runs in place" in found.stdout
    assert f"all stages: {instead:.0f} core-s" in found.stdout

    (tmp_path / "rows.json").write_text('{"not": "rows"}')
    refused = _study_cost(str(tmp_path / "rows.json"))
    assert refused.returncode == 2
    assert "is not a report's rows.json" in refused.stderr.strip().splitlines()[-1]
