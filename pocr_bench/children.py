"""Child processes that never outlive the pocr-bench process that started them.

A program pocr-bench runs (LeRobot's writer, pip making LeRobot's environment, apt-get fetching
Mesa, a local worker) is killed by the kernel when pocr-bench dies, even by SIGKILL, where
nothing of pocr-bench's own could clean up: Linux's parent-death signal. Elsewhere a child may
outlive a killed parent; a clean exit, Ctrl-C or SIGTERM still stop it (``subprocess.run`` kills
its child when interrupted).
"""

from __future__ import annotations

import ctypes
import signal
import subprocess
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a child, before its program starts: SIGKILL when its parent dies (Linux only)."""
    if sys.platform == "linux":
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)


def run_child(command: list[str], **options) -> subprocess.CompletedProcess:
    """``subprocess.run(command, **options)`` in a child that dies with this process."""
    return subprocess.run(command, preexec_fn=die_with_parent, **options)
