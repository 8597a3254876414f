"""`pocr-bench run` and `explain`: a bad argument is one line and exit status 2."""

import json
import subprocess
from pathlib import Path

from ..runs import cli_command, run_cli


def test_bad_run_arguments_are_one_line():
    for args, needle in [
        (["--preset", "huge"], "--preset"),
        (["--preset", "smoke", "--methods", "magic"], "unknown method 'magic'"),
        (["--preset", "smoke", "--tasks", "fly"], "unknown task 'fly'"),
        (["--preset", "smoke", "--address", "auto"], "--address auto names a Ray cluster"),
    ]:
        result = subprocess.run(
            cli_command("run", *args, "--out", "/tmp/never-written"),
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert result.returncode == 2 and result.stderr.count("\n") == 1 and needle in result.stderr, (
            result.stderr
        )


def test_a_command_given_a_finished_runs_folder_refuses_what_it_cannot_do_in_one_line(tmp_path):
    """`explain` with an unknown method among known ones, and `run --report-only` in a folder no
    sweep has run in: exit 2 and one line saying what is wrong, nothing written."""

    out = tmp_path / "run"
    (out / "rows").mkdir(parents=True)
    committed = json.loads((Path(__file__).parents[2] / "reports" / "default" / "rows.json").read_text())
    row = next(r for r in committed if r["method"] == "state" and r["demos"] == 25)
    (out / "rows" / "pick_up_cup__state__seed0__demos25.json").write_text(json.dumps(row))
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    explain = run_cli("explain", "--methods", "nosuch/method", "state", "--out", str(out), "--report-only")
    assert explain.returncode == 2 and explain.stderr.count("\n") == 1
    assert "unknown method 'nosuch/method'" in explain.stderr
    report = run_cli("run", "--methods", "state", "--out", str(out), "--report-only")
    assert report.returncode == 2 and report.stderr.count("\n") == 1
    assert "has no manifest.json: no sweep has run in it yet" in report.stderr, report.stderr
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
