"""A private Ray cluster that nothing off this machine can reach.

Ray's servers listen on every interface whatever address they are given (Ray 2.61: the GCS, the
raylet and the workers on ``*``, the runtime-env agent on the machine's own address), and no Ray
setting moves them all to loopback. So the runner gives the cluster a machine of its own: a new
user, network and PID namespace (with its own /proc, which Ray reads its own process ids from)
whose only interface is loopback, with the sweep's driver as its first process. Every listener
the cluster opens is then on 127.0.0.1 of that namespace, and when the driver dies, however it
dies, the kernel kills every process of the cluster with it.

``pocr-bench run --executor ray`` re-runs itself inside such a namespace (``unshare``, from
util-linux); the process the user started stays outside, passes its signals in and returns the
inner run's exit status.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
from pathlib import Path

from ..children import die_with_parent
from ..errors import UsageError

ENTERED = "POCR_BENCH_LOOPBACK_NAMESPACE"
UNSHARE = ("--user", "--map-root-user", "--net", "--pid", "--mount-proc", "--fork", "--kill-child")
FORWARDED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_SIOCGIFFLAGS, _SIOCSIFFLAGS, _IFF_UP = 0x8913, 0x8914, 0x1


def inside() -> bool:
    """Whether this process runs in the runner's namespace: entered, and loopback its only interface."""
    return os.environ.get(ENTERED) == "1" and [name for _, name in socket.if_nameindex()] == ["lo"]


def bring_up_loopback() -> None:
    """A new network namespace starts with its loopback interface down; Ray needs it up."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as handle:
        request = struct.pack("16sh22x", b"lo", 0)
        flags = struct.unpack("16sh22x", fcntl.ioctl(handle, _SIOCGIFFLAGS, request))[1]
        fcntl.ioctl(handle, _SIOCSIFFLAGS, struct.pack("16sh22x", b"lo", flags | _IFF_UP))


def why_unavailable() -> str | None:
    """None when this machine lets an unprivileged process make the namespace; the reason otherwise."""
    unshare = shutil.which("unshare")
    if sys.platform != "linux" or unshare is None:
        return "it needs Linux and util-linux's unshare"
    probe = subprocess.run([unshare, *UNSHARE, "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        return f"this machine refuses new user namespaces ({probe.stderr.strip() or probe.returncode})"
    return None


def run_inside(argv: list[str]) -> int:
    """Run ``pocr-bench ARGV`` inside a loopback-only namespace and return its exit status."""
    reason = why_unavailable()
    if reason:
        raise UsageError(
            f"a private Ray cluster runs only in a loopback-only network namespace, and {reason}: "
            "use --executor local, or --address of a Ray cluster you run yourself"
        )
    command = [shutil.which("unshare"), *UNSHARE, "--", sys.executable, "-m", "pocr_bench.cli", *argv]
    # Its own process group: a Ctrl-C at the terminal reaches the inner run once, through here.
    # ``unshare`` dies with the runner, and --kill-child passes that on to the run, whose death
    # ends the namespace and so the whole cluster.
    inner = subprocess.Popen(command, env=_inner_environment(), preexec_fn=die_with_parent, process_group=0)
    previous = {
        number: signal.signal(number, lambda number, _: _forward(inner, number)) for number in FORWARDED
    }
    try:
        status = inner.wait()
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)
    return status if status >= 0 else 128 - status


def _forward(unshare: subprocess.Popen, number: int) -> None:
    """``unshare`` ignores SIGINT and SIGTERM while it waits, so they go to the run it started."""
    children = Path(f"/proc/{unshare.pid}/task/{unshare.pid}/children")
    try:
        run = int(children.read_text().split()[0])
    except (OSError, IndexError, ValueError):  # not started yet, or already gone
        unshare.kill()  # --kill-child takes the run, if any, with it
        return
    try:
        os.kill(run, number)
    except ProcessLookupError:
        pass  # it has just finished: its exit status is on the way


def _inner_environment() -> dict:
    # Ray's core warns on every start that a namespace without a route out has no external
    # address; that is the point here, so its start-up log keeps to errors unless asked for more.
    return {"RAY_BACKEND_LOG_LEVEL": "error", **os.environ, ENTERED: "1"}
