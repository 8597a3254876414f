"""A user's own Ray cluster for the tests: a head and a second node started with ``ray start`` on
127.0.0.1, as a lab starts one, and sweeps run on it with ``--address``.

    python -m tests.ray_cluster FOLDER METHOD...

It runs inside a loopback-only namespace (``unshare``, as ``pocr-bench run --executor ray`` uses
for its private cluster), so nothing it opens is reachable from elsewhere and every process it
starts dies with it. In ``FOLDER`` it makes two sweeps of the smoke preset on the cluster:
``whole/``, undisturbed, and ``node-lost/``, during which the second node is killed as a machine
dies (SIGKILL to each of its processes) while it runs a job; a resume follows if that sweep
stopped. It writes ``cluster.json``: the commands' exit status and stderr, the second node's
processes, and which of them were still alive after the sweeps. The test reads it.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pocr_bench.bench.loopback import bring_up_loopback

from .runs import smoke_command

PORT = 6379  # a namespace of its own: every port is free
RAY = str(Path(sys.executable).with_name("ray"))


def _processes() -> dict[int, tuple[int, str]]:
    """Every process of the namespace: pid -> (parent pid, command line)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            command = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue  # gone meanwhile
        found[int(entry.name)] = (parent, command)
    return found


def _descendants(roots: set[int]) -> set[int]:
    processes, found = _processes(), set(roots)
    grew = True
    while grew:
        more = {pid for pid, (parent, _) in processes.items() if parent in found} - found
        found |= more
        grew = bool(more)
    return found


def _alive(pids) -> list[int]:
    alive = []
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.append(pid)
    return alive


def _ray_start(*args) -> None:
    subprocess.run([RAY, "start", "--disable-usage-stats", "--node-ip-address=127.0.0.1", *args], check=True)


def main(folder: Path, methods: list[str]) -> None:
    bring_up_loopback()
    folder.mkdir(parents=True, exist_ok=True)
    # Ray's token authentication, as its docs set a cluster up: a token file every node and driver reads.
    token = folder / "ray-token"
    token.write_text(secrets.token_hex(32))
    os.environ |= {"RAY_AUTH_TOKEN_PATH": str(token), "RAY_BACKEND_LOG_LEVEL": "error"}
    address = f"127.0.0.1:{PORT}"
    # Its own temporary folder, short for the sockets' path limit: no other Ray on this machine
    # takes this cluster for its own.
    temporary = Path(tempfile.mkdtemp(prefix="ray-", dir="/tmp"))
    _ray_start(
        "--head", f"--port={PORT}", "--num-cpus=1", "--include-dashboard=false", f"--temp-dir={temporary}"
    )
    before = set(_processes())
    _ray_start(f"--address={address}", "--num-cpus=1")
    second_node = set(_processes()) - before  # its raylet, log monitor and agents
    report: dict = {"second_node_started": sorted(second_node)}
    sweep = ["--executor", "ray", "--address", address, "--methods", *methods]

    whole = subprocess.run(smoke_command(folder / "whole", *sweep), capture_output=True, text=True)
    report["whole"] = {"returncode": whole.returncode, "stderr": whole.stderr[-4000:]}

    lost = subprocess.Popen(smoke_command(folder / "node-lost", *sweep), stderr=subprocess.PIPE, text=True)
    raylet = next(pid for pid in second_node if "raylet/raylet" in _processes().get(pid, (0, ""))[1])
    deadline = time.time() + 600
    while time.time() < deadline and lost.poll() is None:
        running = [  # a worker of the second node that is in one of the sweep's jobs
            pid for pid in _descendants({raylet}) if "ray::_worker" in _processes().get(pid, (0, ""))[1]
        ]
        if running:
            time.sleep(2.0)  # well into its run
            break
        time.sleep(0.1)
    killed = _descendants(second_node)
    report["killed_during_a_job"] = bool(running)
    for pid in killed:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    _, stderr = lost.communicate(timeout=900)
    report["node_lost"] = {"returncode": lost.returncode, "stderr": stderr[-4000:], "killed": sorted(killed)}
    if lost.returncode != 0:
        resumed = subprocess.run(smoke_command(folder / "node-lost", *sweep), capture_output=True, text=True)
        report["resumed"] = {"returncode": resumed.returncode, "stderr": resumed.stderr[-4000:]}
    time.sleep(2.0)  # a process that outlived its node, or its job, would still be here after this
    report["survivors"] = [
        {"pid": pid, "command": _processes().get(pid, (0, ""))[1]} for pid in _alive(killed | second_node)
    ]
    # On the surviving node: no worker still in a job of a sweep that has ended.
    report["jobs_still_running"] = [
        command for pid, (_, command) in _processes().items() if "ray::_worker" in command and _alive([pid])
    ]
    subprocess.run([RAY, "stop", "--force"], capture_output=True)
    shutil.rmtree(temporary, ignore_errors=True)
    (folder / "cluster.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:])
