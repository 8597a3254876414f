"""The segmenter check on demo files: ground truth scores perfectly, the weight-free segmenter
runs with screening and without, counting each object's misses."""

import json
import subprocess
import sys

from pocr_bench.bench.segcheck import most_missed, run_segcheck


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


def test_each_object_s_misses_are_counted_with_screening_on_and_off(demos):
    """Every visible object is counted under its name, and its misses and wrong bindings add up
    to the frames the binding accuracy counts as wrong."""
    for screening in (True, False):
        report = run_segcheck(demos, "felzenszwalb", max_demos=2, screening=screening)
        assert report["screening"] is screening
        assert (report["screening_fit_seconds"] is not None) is screening
        objects = report["objects"]
        assert {"target_cup", "distractor_cup"} <= set(objects)  # each object the accuracy counts
        assert sum(o["visible"] for o in objects.values()) == report["bindings_counted"]
        wrong = sum(o["missed"] + o["misbound"] for o in objects.values())
        assert wrong == round((1 - report["binding_accuracy"]) * report["bindings_counted"])
        assert all(0 <= o["missed"] + o["misbound"] <= o["visible"] for o in objects.values())


def test_the_objects_missed_most_are_named_with_their_rates():
    report = {
        "objects": {
            "bin": {"visible": 10, "missed": 1, "misbound": 0},
            "rubbish": {"visible": 8, "missed": 4, "misbound": 2},
            "tomato": {"visible": 0, "missed": 0, "misbound": 0},
            "plant": {"visible": 5, "missed": 0, "misbound": 5},
        }
    }
    assert most_missed(report) == "rubbish 50 %, bin 10 %"
    assert most_missed({"objects": {"bin": {"visible": 4, "missed": 0, "misbound": 1}}}) == "none"


def test_segcheck_can_turn_screening_off_from_the_command_line(demos):
    result = subprocess.run(
        [sys.executable, "-m", "pocr_bench.cli", "segcheck", "--data", str(demos), "--where", "felzenszwalb"]
        + ["--max-demos", "1", "--screening", "off"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    (line,) = [line for line in result.stdout.splitlines() if line.startswith("pick_up_cup")]
    assert line.split()[2] == "off" and "screening fitted" not in result.stdout
