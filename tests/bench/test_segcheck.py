"""The segmenter check on demo files: ground truth scores perfectly, the weight-free segmenter
runs with screening."""

import json
import subprocess
import sys

from pocr_bench.bench.segcheck import run_segcheck


def test_segcheck_gt_is_perfect_and_reports_json(demos, tmp_path):
    report_path = tmp_path / "segcheck.json"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pocr_bench.cli",
            "segcheck",
            "--data",
            str(demos),
            "--where",
            "gt",
            "--report-json",
            str(report_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(report_path.read_text())
    assert {"task", "where", "frames", "fg_ari_mean", "binding_accuracy"} <= set(report)
    assert report["task"] == "pick_up_cup" and report["frames"] > 10
    assert report["fg_ari_mean"] == 1.0 and report["binding_accuracy"] >= 0.99
    assert "binding acc." in result.stdout


def test_segcheck_weight_free_runs_with_screening(demos):
    report = run_segcheck(demos, "felzenszwalb", max_demos=2)
    assert report["screening"] and report["screening_fit_seconds"] > 0
    assert 0.0 < report["fg_ari_mean"] <= 1.0 and 0.0 <= report["binding_accuracy"] <= 1.0
