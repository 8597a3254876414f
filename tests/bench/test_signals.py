"""Stopping a sweep or a collection: workers die with their runner, and nothing half-written is left."""

import os
import subprocess
import sys
import time

import pytest

from ..runs import cli_command, needs_a_private_ray_cluster, smoke_command, start_smoke_run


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


def test_stale_staging_files_are_removed_at_the_next_start(tmp_path):
    from pocr_bench.demos.dataset import collect
    from pocr_bench.io import remove_stale_staging

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".close_box.h5.tmp-{dead.pid}"
    live = tmp_path / f".close_box.h5.tmp-{os.getpid()}"
    stale.write_bytes(b"half a file")
    live.write_bytes(b"another collection, still running")
    assert remove_stale_staging(tmp_path, "close_box.h5") == [stale] and live.exists()
    live.unlink()
    stale.write_bytes(b"half a file")
    collect("close_box", 1, seed=0, out_dir=tmp_path, image_size=32, progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["close_box.h5"]


def test_a_terminated_collection_cleans_up(tmp_path):
    process = subprocess.Popen(
        cli_command(
            "collect", "--task", "close_box", "--num-demos", "50", "--out", str(tmp_path), "--no-progress"
        ),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob(".close_box.h5.tmp-*")):
        time.sleep(0.05)
    process.terminate()
    _, stderr = process.communicate(timeout=60)
    assert process.returncode == 143 and "terminated" in stderr
    assert list(tmp_path.iterdir()) == []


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
