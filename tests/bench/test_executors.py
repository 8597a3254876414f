"""The sweep's workers, local or on Ray: they die with their runner and stop when it is stopped,
leaving nothing half-written; one lost worker or node costs only its own run; and on a user's
own Ray cluster (``--address``, two nodes started with ``ray start`` on loopback, set up by
tests/ray_cluster.py) the rows are those of local workers."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from pocr_bench.bench.executors import _init_worker, _stop_worker
from pocr_bench.bench.loopback import UNSHARE, why_unavailable
from pocr_bench.cli.main import _terminate

from ..runs import (
    cli_command,
    needs_a_private_ray_cluster,
    rows_of,
    run_smoke,
    smoke_command,
    start_smoke_run,
)


def _children(pid: int) -> list[int]:
    path = f"/proc/{pid}/task/{pid}/children"
    return [int(c) for c in open(path).read().split()] if os.path.exists(path) else []


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (killed, not yet reaped by init) counts as gone
    return open(f"/proc/{pid}/stat").read().split(")")[-1].split()[0] != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signals and /proc are Linux's")
def test_workers_die_with_a_killed_runner(tmp_path):
    command = smoke_command(tmp_path / "run", "--workers", "2", "--methods", "pocr/gt-effnet", "effnet")
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while time.time() < deadline and len(_children(process.pid)) < 2 and process.poll() is None:
        time.sleep(0.1)
    workers = _children(process.pid)
    assert len(workers) >= 2, "the pool never started"
    process.kill()  # SIGKILL to the runner alone, not its process group
    process.wait()
    deadline = time.time() + 5  # well before a job could finish and let an orphan exit on its own
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.2)
    assert not any(_alive(w) for w in workers)


def test_a_terminated_runner_stops_its_workers_at_once(tmp_path):
    process = start_smoke_run(tmp_path / "run", "--workers", "2", "--methods", "pocr/gt-effnet", "effnet")
    deadline = time.time() + 300
    while time.time() < deadline and len(_children(process.pid)) < 2 and process.poll() is None:
        time.sleep(0.1)
    workers = _children(process.pid)
    process.terminate()
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143 and "terminated" in stderr, stderr
    assert not any(_alive(w) for w in workers)  # stopped, not left to finish their runs
    assert not list((tmp_path / "run").rglob(".*.tmp-*"))  # no staging file left behind


def test_terminated_workers_remove_the_recordings_they_were_writing(tmp_path):
    """SIGTERM while local workers record rollouts: each worker unwinds its run, so no staging
    recording is left (before, the workers died at once and left ``.<name>.rrd.tmp-PID``)."""
    out = tmp_path / "run"
    process = subprocess.Popen(
        cli_command("run", "--preset", "smoke", "--out", str(out))
        + ["--no-progress", "--workers", "2", "--methods", "state", "pocr/gt-none", "--rerun-episodes", "2"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 400  # until a worker is writing a recording
    while time.time() < deadline and process.poll() is None and not list(out.rglob(".*.rrd.tmp-*")):
        time.sleep(0.05)
    assert process.poll() is None, process.stderr.read()
    process.terminate()
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143 and stderr.strip().splitlines()[-1] == "pocr-bench: terminated", stderr
    assert "Traceback" not in stderr
    assert not list(out.rglob(".*.tmp-*"))


def test_a_terminated_ray_sweep_stops_with_the_runner_s_one_line(tmp_path):
    """Ray replaces the SIGTERM handler as it starts; the runner puts its own back, so a Ray sweep
    stops as a local one does (one line, 143), not with Ray's stack dump and SIGABRT."""
    needs_a_private_ray_cluster()
    process = start_smoke_run(tmp_path / "run", "--workers", "1", "--methods", "state", "--executor", "ray")
    psutil = pytest.importorskip("psutil", reason="Ray installs psutil")

    def running_a_run() -> bool:  # a Ray worker names itself after the function it runs
        try:
            return any(
                c.name() == "ray::_worker" for c in psutil.Process(process.pid).children(recursive=True)
            )
        except psutil.Error:
            return False

    deadline = time.time() + 300  # until the cluster has started and runs the job
    while time.time() < deadline and process.poll() is None and not running_a_run():
        time.sleep(0.2)
    process.terminate()
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 143 and stderr.strip().splitlines()[-1] == "pocr-bench: terminated", stderr


def _is_worker(pid: str) -> bool:
    """A runner's child that is one of its workers (a fork of it), not a git it started."""
    try:
        return b"pocr_bench.cli" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:  # gone already
        return False


def test_a_worker_killed_for_memory_takes_only_its_own_run(smoke_run, tmp_path):
    out, _, _ = smoke_run
    victim = tmp_path / "killed"
    methods = ["--methods", "state", "effnet", "pocr/gt-effnet", "pocr/gt-effnet/rnn"]
    process = subprocess.Popen(
        smoke_command(victim, "--workers", "2", *methods),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    children = Path(f"/proc/{process.pid}/task/{process.pid}/children")
    deadline, killed = time.time() + 300, None
    while time.time() < deadline and killed is None and process.poll() is None:
        workers = [
            pid for pid in (children.read_text().split() if children.exists() else []) if _is_worker(pid)
        ]
        if workers:
            time.sleep(1.0)  # into its run
            try:
                os.kill(int(workers[0]), signal.SIGKILL)  # as the kernel's out-of-memory killer does
                killed = int(workers[0])
            except ProcessLookupError:  # it finished its runs in that second: take the next worker
                pass
        time.sleep(0.05)
    _, stderr = process.communicate(timeout=600)
    assert killed is not None and process.returncode == 1, stderr
    (line,) = [line for line in stderr.splitlines() if line.startswith("pocr-bench: error:")]
    assert "1 run(s) lost with their workers (the worker of pick_up_cup" in line
    assert "was killed by SIGKILL, most likely by the kernel for want of memory" in line
    assert "run the sweep again to redo them" in line and "Traceback" not in stderr
    # The runs beside it went on and finished; a restart redoes the lost one alone.
    assert len(list((victim / "rows").glob("*.json"))) == 3
    again = run_smoke(victim, "--workers", "2", *methods)
    assert again.returncode == 0, again.stderr
    expected = {key: row for key, row in rows_of(out).items() if key[1] in methods[1:]}
    assert rows_of(victim) == expected and len(expected) == 4


def _worker_signals() -> tuple:
    return signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)


def test_workers_leave_ctrl_c_and_sigterm_to_the_runner():
    """A forked worker inherits the runner's SIGTERM handler (which raises to clean up and says so);
    a worker stopped by the runner must clean up and exit quietly with a handler of its own
    instead of printing the runner's line and traceback."""
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        with ProcessPoolExecutor(1, initializer=_init_worker, initargs=(os.getpid(),)) as pool:
            assert pool.submit(_worker_signals).result() == (signal.SIG_IGN, _stop_worker)
    finally:
        signal.signal(signal.SIGTERM, previous)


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
