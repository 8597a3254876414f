"""The private Ray cluster's own network: nothing off the machine can reach it, nothing outlives it."""

import ipaddress
import time
from pathlib import Path

import pytest

from pocr_bench.bench import loopback
from pocr_bench.bench.executors import execute_on_ray
from pocr_bench.cli import main
from pocr_bench.errors import UsageError

from ..runs import start_smoke_run


def _listening(pid: int) -> list:
    """The listening TCP sockets of the network namespace ``pid`` is in, as addresses."""
    found = []
    for table, width in (("tcp", 8), ("tcp6", 32)):
        for line in Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            if state != "0A":  # LISTEN
                continue
            hexed = local.split(":")[0]
            # The kernel prints each 32-bit word of the address in host (little-endian) order.
            packed = b"".join(bytes.fromhex(hexed[i : i + 8])[::-1] for i in range(0, width, 8))
            found.append(ipaddress.ip_address(packed))
    return found


def _is_loopback(address) -> bool:
    mapped = getattr(address, "ipv4_mapped", None)
    return address.is_loopback or bool(mapped and mapped.is_loopback)


def test_a_private_ray_cluster_listens_on_loopback_only_and_dies_with_the_runner(tmp_path):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'pocr-bench[ray]'")
    psutil = pytest.importorskip("psutil", reason="Ray installs psutil")
    reason = loopback.why_unavailable()
    if reason:
        pytest.skip(f"no loopback-only namespace here: {reason}")
    process = start_smoke_run(tmp_path / "run", "--workers", "1", "--methods", "state", "--executor", "ray")
    try:
        deadline = time.time() + 300  # until the cluster has started and runs the job
        cluster: list = []
        while time.time() < deadline and process.poll() is None:
            try:
                cluster = psutil.Process(process.pid).children(recursive=True)
            except psutil.Error:
                cluster = []
            if any(p.name() == "ray::_worker" for p in cluster if p.is_running()):
                break
            time.sleep(0.2)
        assert process.poll() is None, process.stderr.read()
        pids = {p.pid for p in cluster}
        names = {p.name() for p in cluster}
        assert {"gcs_server", "raylet"} <= names, names

        # On this machine's network: not one listener of the cluster.
        ours = [c for c in psutil.net_connections(kind="inet") if c.status == "LISTEN" and c.pid in pids]
        assert ours == [], ours
        # On the cluster's own network: loopback only, and every listener on it.
        gcs = next(p.pid for p in cluster if p.name() == "gcs_server")
        interfaces = [
            line.split(":")[0].strip() for line in Path(f"/proc/{gcs}/net/dev").read_text().splitlines()[2:]
        ]
        assert interfaces == ["lo"]
        inside = _listening(gcs)
        assert inside and all(_is_loopback(a) for a in inside), inside

        process.kill()  # SIGKILL of the runner the user started: the whole cluster goes with it
        process.wait(timeout=30)
        deadline = time.time() + 10
        while time.time() < deadline and any(psutil.pid_exists(pid) and _alive(psutil, pid) for pid in pids):
            time.sleep(0.1)
        left = [pid for pid in pids if psutil.pid_exists(pid) and _alive(psutil, pid)]
        assert left == [], [psutil.Process(pid).name() for pid in left]
    finally:
        if process.poll() is None:
            process.kill()


def _alive(psutil, pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def test_a_private_ray_cluster_is_refused_outside_the_namespace(monkeypatch):
    pytest.importorskip("ray", reason="Ray is an optional extra: pip install 'pocr-bench[ray]'")

    monkeypatch.delenv(loopback.ENTERED, raising=False)
    with pytest.raises(UsageError, match="loopback-only namespace"):
        next(execute_on_ray([], workers=1, address=None, gpus_per_job=0))


def test_a_machine_without_the_namespace_gets_one_line_naming_the_ways_out(monkeypatch, capsys, tmp_path):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(loopback.shutil, "which", lambda name: None)
    assert main(["run", "--preset", "smoke", "--methods", "state", "--executor", "ray", "--out", "x"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "util-linux's unshare" in line and "--executor local" in line and "--address" in line
    assert not Path("x").exists()
