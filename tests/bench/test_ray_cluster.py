"""The sweep on a user's own Ray cluster (``--address``): two nodes started with ``ray start`` on
loopback give the rows of local workers, and losing the second node in the middle of a sweep
costs nothing but time (tests/ray_cluster.py sets the cluster up)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pocr_bench.bench.loopback import UNSHARE, why_unavailable

from ..runs import rows_of

METHODS = ["state", "effnet", "pocr/gt-effnet"]


@pytest.mark.slow
def test_a_two_node_cluster_gives_the_rows_of_local_workers_and_survives_a_lost_node(smoke_run, tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'pocr-bench[ray]'")
    reason = why_unavailable()
    if reason:
        pytest.skip(f"the cluster's loopback-only namespace cannot be made here: {reason}")
    out, _, _ = smoke_run
    folder = tmp_path / "cluster"
    helper = subprocess.run(
        [
            shutil.which("unshare"),
            *UNSHARE,
            "--",
            sys.executable,
            "-m",
            "tests.ray_cluster",
            str(folder),
            *METHODS,
        ],
        cwd=Path(__file__).parents[2],
        capture_output=True,
        text=True,
        timeout=2400,
    )
    assert helper.returncode == 0, helper.stderr[-3000:]
    report = json.loads((folder / "cluster.json").read_text())
    expected = {key: row for key, row in rows_of(out).items() if key[1] in METHODS}
    assert len(expected) == len(METHODS)
    # Undisturbed: the rows of local workers, field for field.
    assert report["whole"]["returncode"] == 0, report["whole"]["stderr"]
    assert rows_of(folder / "whole") == expected
    # The second node killed while it ran a job: Ray runs that job again on the head, or the sweep
    # stops in one line and a resume finishes it. Either way the rows are the same.
    assert report["killed_during_a_job"]
    lost = report["node_lost"]
    if lost["returncode"] != 0:
        assert (
            len([line for line in lost["stderr"].splitlines() if line.startswith("pocr-bench: error:")]) == 1
        )
        assert report["resumed"]["returncode"] == 0, report["resumed"]["stderr"]
    assert rows_of(folder / "node-lost") == expected
    # Nothing left behind: no process of the lost node, no job still running, no staging file.
    assert report["survivors"] == [] and report["jobs_still_running"] == []
    for sweep in ("whole", "node-lost"):
        assert not [p for p in (folder / sweep).rglob(".*.tmp-*")], sweep
        invocation = json.loads((folder / sweep / "manifest.json").read_text())["invocations"][-1]
        assert invocation["executor"] == "ray" and invocation["finished"] is not None
