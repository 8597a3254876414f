"""``pocr-bench view``: open recordings in the stock rerun viewer, bound to localhost only."""

from __future__ import annotations

import ctypes
import os
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

from ..errors import UsageError

LOCALHOST = "127.0.0.1"
GRPC_PORT = 9876  # rerun's default; the web viewer page fetches the recording from it
STARTUP_S = 20.0  # how long a starting viewer may take to listen before it is left to itself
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


def damage(path: Path) -> str | None:
    """Why rerun's own reader cannot take the recording at ``path`` whole, or None: it is
    decoded to its last chunk, and a complete one ends with the footer rerun writes last."""
    from rerun.chunk import RrdReader  # noqa: PLC0415 (start-up: a bad path is refused before rerun loads)

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            for _ in RrdReader(path).stream().to_chunks():
                pass
        except (RuntimeError, ValueError, OSError) as e:
            return f"it cannot be decoded: {str(e).splitlines()[0]}"
    if any("no footer" in str(w.message) for w in caught):
        return "it ends before rerun's footer: truncated, or still being written"
    return None


def recordings(path: str | os.PathLike) -> list[Path]:
    """The ``.rrd`` file at ``path``, or every one in the folder ``path`` that rerun can read
    whole (a damaged one in a folder is named in a warning and left out)."""
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob("*.rrd"))
        for special in [file for file in found if not file.is_file()]:  # a FIFO would never end
            print(f"pocr-bench: warning: {special} is not a regular file; it is not served", file=sys.stderr)
        found = [file for file in found if file.is_file()]
        if not found:
            raise UsageError(
                f"{path} holds no .rrd recordings: write some with "
                f"`pocr-bench collect --rerun {shlex.quote(str(path))}` or "
                f"`pocr-bench segcheck --rerun {shlex.quote(str(path))}`"
            )
        good = []
        for file in found:
            why = damage(check_header(file))
            if why is None:
                good.append(file)
            else:
                print(f"pocr-bench: warning: {file} is damaged ({why}); it is not served", file=sys.stderr)
        if not good:
            raise UsageError(f"every recording in {path} is damaged: write them again")
        return good
    if path.exists() and not path.is_file():
        raise UsageError(f"recording {path} is not a regular file: pass an .rrd file or a folder of them")
    if not path.is_file():
        raise UsageError(f"recording {path} does not exist: pass an .rrd file or a folder of them")
    if path.suffix != ".rrd":
        raise UsageError(f"{path} is not a rerun recording: pass an .rrd file or a folder of them")
    why = damage(check_header(path))
    if why is not None:
        raise UsageError(f"{path} is damaged ({why}): write it again")
    return [path]


def layouts(files: list[Path]) -> list[Path]:
    """The layout files beside the recordings (one per recording kind and slot count; each applies
    to its own kind's recordings)."""
    return sorted({p for f in files for p in f.parent.glob("pocr-bench-*.rbl")})


def viewer_command(
    files: list[Path], web: bool, web_port: int = 9090, grpc_port: int = GRPC_PORT, launcher=None
) -> list[str]:
    """The rerun command line; its servers listen on localhost only (rerun's default is every
    interface). ``launcher``: what starts rerun (default ``python -m rerun``)."""
    command = [*(launcher or [sys.executable, "-m", "rerun"]), "--bind", LOCALHOST, "--port", str(grpc_port)]
    if web:
        command += ["--serve-web", "--web-viewer-port", str(web_port)]
    return command + [str(f) for f in files]


def rerun_binary() -> list[str]:
    """The viewer binary itself, which `python -m rerun` would run as its child: started directly,
    it is the one process to stop, and it dies with this one (see :func:`_die_with_parent`)."""
    import rerun_cli  # noqa: PLC0415 (start-up: rerun loads only to serve)

    override = os.environ.get("RERUN_CLI_PATH")  # rerun's own switch for another binary
    binary = Path(override) if override else Path(rerun_cli.__file__).parent / "rerun"
    return [str(binary)] if binary.is_file() else [sys.executable, "-m", "rerun"]


def _die_with_parent() -> None:
    """In the served viewer, before it runs: the kernel sends it SIGTERM when `view` dies, even by
    SIGKILL, so no viewer keeps serving for a `view` that is gone (Linux; elsewhere a no-op)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return


def has_display() -> bool:
    return sys.platform != "linux" or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def free_port() -> int:
    """A TCP port on localhost that nothing listens on now."""
    with socket.socket() as probe:
        probe.bind((LOCALHOST, 0))
        return probe.getsockname()[1]


def check_free(port: int, option: str) -> int:
    """``port`` when nothing on localhost holds it; one line naming the fix otherwise (a second
    viewer on a taken port would hand its recordings to whatever holds it)."""
    with socket.socket() as probe:
        try:
            probe.bind((LOCALHOST, port))
        except OSError:
            raise UsageError(
                f"port {port} on {LOCALHOST} is in use (another viewer?): pass another {option}, "
                "or leave it out to take a free one"
            ) from None
    return port


def _accepts(port: int) -> bool:
    with socket.socket() as probe:
        probe.settimeout(0.2)
        return probe.connect_ex((LOCALHOST, port)) == 0


def start_viewer(command: list[str], ports: list[int], detach: bool) -> tuple[subprocess.Popen, str | None]:
    """Start the viewer and wait until it listens on ``ports``; a viewer that exits first is one
    line with its own last error line (exit status 2). A detached viewer's output goes to a log
    file (returned with it); a foreground one's is passed through to this process's stderr."""
    said: list[str] = []
    if detach:
        log = tempfile.mkstemp(prefix="pocr-bench-viewer-", suffix=".log")[1]
        with open(log, "w") as out:
            viewer = subprocess.Popen(
                command,
                env=viewer_environment(),
                start_new_session=True,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
    else:
        log = None
        # Its own process group: `python -m rerun` runs the viewer binary as a child, and both must
        # go when this process stops (see stop_viewer).
        viewer = subprocess.Popen(
            command,
            env=viewer_environment(),
            start_new_session=True,
            preexec_fn=_die_with_parent,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        echo = threading.Thread(target=_pass_through, args=(viewer.stdout, said), daemon=True)
        echo.start()
    deadline = time.monotonic() + STARTUP_S
    try:
        while time.monotonic() < deadline and not all(_accepts(port) for port in ports):
            if viewer.poll() is not None:
                if detach:
                    said = Path(log).read_text(errors="replace").splitlines()
                else:
                    echo.join(timeout=5)
                lines = [line.strip() for line in said if line.strip()]
                last = lines[-1] if lines else f"exit status {viewer.returncode}, nothing printed"
                raise UsageError(f"the rerun viewer stopped as it started: {last}")
            time.sleep(0.1)
    except BaseException:  # interrupted while it starts: leave no viewer behind
        stop_viewer(viewer)
        raise
    return viewer, log


def stop_viewer(viewer: subprocess.Popen) -> None:
    """Stop a viewer and every process it started (its process group)."""
    for sig, wait_s in ((signal.SIGTERM, 10), (signal.SIGKILL, None)):
        try:
            os.killpg(viewer.pid, sig)
        except ProcessLookupError:
            break
        try:
            viewer.wait(timeout=wait_s)
            break
        except subprocess.TimeoutExpired:
            continue


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def _pass_through(stream, said: list[str]) -> None:
    for line in stream:
        said.append(line)
        sys.stderr.write(line)
    stream.close()


def view(
    path: str | os.PathLike, web: bool = False, web_port: int | None = None, grpc_port: int | None = None
) -> int:
    files = recordings(path)
    count = len(files)
    files += layouts(files)
    if not web and not has_display():
        shown = shlex.join(str(f) for f in files)  # the layout files too, or the viewer lays out on its own
        print(
            "no display here. Either serve the viewer on localhost and open it in a browser:\n"
            f"  pocr-bench view {shlex.quote(str(path))} --web\n"
            "or copy the recordings to a machine with a display and run there:\n"
            f"  rerun {shown}"
        )
        return 0
    grpc_port = free_port() if grpc_port is None else check_free(grpc_port, "--port")
    if web:
        web_port = free_port() if web_port is None else check_free(web_port, "--web-port")
    command = viewer_command(files, web, web_port, grpc_port, launcher=rerun_binary() if web else None)
    if not web:
        viewer, log = start_viewer(command, [grpc_port], detach=True)
        print(f"opened {count} recording(s) in the rerun viewer (pid {viewer.pid}, its output: {log})")
        return 0
    # Stopped by Ctrl-C or by a plain `kill`, the served viewer goes with this process.
    previous = signal.signal(signal.SIGTERM, _interrupt)
    viewer = None
    try:
        viewer, _ = start_viewer(command, [grpc_port, web_port], detach=False)
        address = f"http://{LOCALHOST}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{LOCALHOST}%3A{grpc_port}%2Fproxy"
        print(
            f"serving {count} recording(s) at {address} (from another machine: "
            f"`ssh -L {web_port}:{LOCALHOST}:{web_port} -L {grpc_port}:{LOCALHOST}:{grpc_port} HOST`); "
            "Ctrl-C stops it",
            flush=True,
        )
        return viewer.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        if viewer is not None:
            stop_viewer(viewer)
        signal.signal(signal.SIGTERM, previous)
