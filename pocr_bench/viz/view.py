"""``pocr-bench view``: open recordings in the stock rerun viewer, bound to localhost only."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from ..errors import UsageError

LOCALHOST = "127.0.0.1"
GRPC_PORT = 9876  # rerun's default; the web viewer page fetches the recording from it
RRD_MAGIC = b"RRF"  # every .rrd file starts with it, then its format version
# rerun sends usage analytics from its viewer unless told not to. It sends none when ``CI`` is set
# (its own rule, checked in rerun-sdk 0.46: no notice, no analytics files), so the viewer we spawn
# gets ``CI=1`` unless the user opts in with POCR_RERUN_ANALYTICS=1.
ANALYTICS_OPT_IN = "POCR_RERUN_ANALYTICS"


def viewer_environment() -> dict[str, str]:
    """The environment for a spawned rerun viewer: analytics off unless the user opted in."""
    environment = dict(os.environ)
    if environment.get(ANALYTICS_OPT_IN) != "1":
        environment["CI"] = "1"
    return environment


def check_header(path: Path) -> Path:
    """``path`` if it starts like a rerun recording; one line naming it otherwise."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as e:
        raise UsageError(f"recording {path} cannot be read ({e.strerror or e})") from None
    if not head.startswith(RRD_MAGIC):
        raise UsageError(
            f"{path} is not a rerun recording (it does not start with an .rrd header): "
            "pass a file written by pocr-bench"
        )
    return path


def recordings(path: str | os.PathLike) -> list[Path]:
    """The ``.rrd`` file at ``path``, or every one in the folder ``path``."""
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob("*.rrd"))
        if not found:
            raise UsageError(
                f"{path} holds no .rrd recordings: write some with "
                f"`pocr-bench collect --rerun {path}` or `pocr-bench segcheck --rerun {path}`"
            )
        return [check_header(p) for p in found]
    if not path.is_file():
        raise UsageError(f"recording {path} does not exist: pass an .rrd file or a folder of them")
    if path.suffix != ".rrd":
        raise UsageError(f"{path} is not a rerun recording: pass an .rrd file or a folder of them")
    return [check_header(path)]


def layouts(files: list[Path]) -> list[Path]:
    """The layout files beside the recordings, the one with most slots last (the viewer makes the
    last one active)."""
    found = {p for f in files for p in f.parent.glob("pocr-bench-*-slots.rbl")}
    return sorted(found, key=lambda p: int(p.name.split("-")[2]) if p.name.split("-")[2].isdigit() else -1)


def viewer_command(files: list[Path], web: bool, web_port: int = 9090) -> list[str]:
    """The rerun command line; its servers listen on localhost only (rerun's default is every interface)."""
    command = [sys.executable, "-m", "rerun", "--bind", LOCALHOST, "--port", str(GRPC_PORT)]
    if web:
        command += ["--serve-web", "--web-viewer-port", str(web_port)]
    return command + [str(f) for f in files]


def has_display() -> bool:
    return sys.platform != "linux" or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def view(path: str | os.PathLike, web: bool = False, web_port: int = 9090) -> int:
    files = recordings(path)
    count = len(files)
    files += layouts(files)
    command = viewer_command(files, web, web_port)
    if web:
        address = f"http://{LOCALHOST}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{LOCALHOST}%3A{GRPC_PORT}%2Fproxy"
        print(
            f"serving {count} recording(s) at {address} (from another machine: "
            f"`ssh -L {web_port}:{LOCALHOST}:{web_port} -L {GRPC_PORT}:{LOCALHOST}:{GRPC_PORT} HOST`); Ctrl-C stops it",
            flush=True,
        )
        return subprocess.call(command, env=viewer_environment())
    if not has_display():
        shown = " ".join(str(f) for f in files)  # the layout files too, or the viewer lays out on its own
        print(
            "no display here. Either serve the viewer on localhost and open it in a browser:\n"
            f"  pocr-bench view {path} --web\n"
            "or copy the recordings to a machine with a display and run there:\n"
            f"  rerun {shown}"
        )
        return 0
    viewer = subprocess.Popen(
        command,
        env=viewer_environment(),
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    print(f"opened {count} recording(s) in the rerun viewer (pid {viewer.pid})")
    return 0
