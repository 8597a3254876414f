"""The parity report: both simulators on the same seeds."""

import json

from pocr_bench.bench.parity import task_parity, write_reports

from ..conftest import require_sapien


def test_parity_report_compares_both_backends(tmp_path):
    require_sapien()

    report = task_parity("pick_up_cup", episodes=2, image_size=64)
    assert report["episodes"] == 2 and len(report["per_episode"]) == 2
    for backend in ("pybullet", "sapien"):
        assert report[backend]["successes"] == 2
        assert report[backend]["mean_keyframes"] >= 3
    # Same seed, same placement on both simulators: the cups start within a few millimetres.
    assert report["mean_start_position_difference_m"] < 0.005
    assert report["mask_frames"] == 8
    for name, iou in report["mask_iou"].items():
        assert 0.6 < iou <= 1.0, name
    paths = write_reports(report, tmp_path)
    assert json.loads(paths["task"].read_text())["task"] == "pick_up_cup"
    assert "`pick_up_cup` | 2 | 2/2 | 2/2" in paths["markdown"].read_text()
    assert not list(tmp_path.glob(".*"))  # no staging file left behind
