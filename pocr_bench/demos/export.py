"""Demo files for other toolkits: a LeRobotDataset (format v3.0), written by LeRobot itself.

LeRobot 0.4.4, the newest release for Python 3.11, pins torch < 2.11 and rerun-sdk < 0.27, which
conflict with pocr-bench's; so it lives in an environment of its own (:func:`make_lerobot_environment`),
and the export runs LeRobot's writer there (``lerobot_writer.py``, which needs only h5py and numpy
besides). pocr-bench checks the demo file first and moves the dataset into place only when the
writer has finished.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

from ..children import run_child
from ..errors import UsageError
from ..io import alive, remove_stale_staging, staging_path, write_text_atomic
from ..task.spec import load_task
from .reader import read_demos

WRITER = Path(__file__).with_name("lerobot_writer.py")
# Tested here: LeRobot without its pins, and what it imports to load, write and train ACT.
LEROBOT = "lerobot==0.4.4"
LEROBOT_DEPENDENCIES = (
    "datasets<5",
    "av<16",
    "huggingface-hub<0.36",
    "draccus==0.10.0",
    "diffusers<0.36",
    "jsonlines",
    "deepdiff",
    "termcolor",
    "einops",
    "packaging<26",
    "psutil",
    "pyyaml",
    "safetensors",
    "pyserial",
)
WITHOUT_DEPENDENCIES = ("accelerate",)


def default_lerobot_environment() -> Path:
    """``$POCR_LEROBOT_ENV``, else beside the cache: an environment is no cache entry, so a
    ``POCR_CACHE_DIR`` of its own (a test's, a run's) does not move it."""
    cache = os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache"))
    return Path(os.environ.get("POCR_LEROBOT_ENV") or Path(cache) / "pocr-bench" / "lerobot-env")


def lerobot_python(given: str | None = None) -> Path:
    """The Python that runs LeRobot: ``given``, else the environment ``pocr-bench lerobot-env`` made."""
    # A path given is a file, relative to the working directory, never a name looked up on PATH
    # (Path("./python3") prints as "python3"); absolute, not resolved, so a venv's link stays one.
    python = Path(os.path.abspath(given)) if given else default_lerobot_environment() / "bin" / "python"
    if not python.is_file():
        source = "--lerobot-python" if given else f"the LeRobot environment {python.parent.parent}"
        raise UsageError(
            f"{source}: no Python at {python}: make the environment with `pocr-bench lerobot-env`"
            + ("" if given else " (or pass --lerobot-python)")
        )
    return python


# In the environment's folder while it is being made: the maker's pid.
MAKING = ".pocr-bench-making"


def make_lerobot_environment(folder: Path) -> Path:
    """A virtual environment with LeRobot and its tested dependencies; torch, h5py and numpy are
    the project's own, seen through a ``.pth`` file (their versions are the ones that work here)."""
    if any(folder.glob("lib/python*/site-packages/pocr_bench_project.pth")):
        # Made before, maybe by another checkout of the project: it sees this one's packages now.
        _see_project_packages(folder)
    if _has_lerobot(folder):
        return folder  # made before: making it again would only download the same
    if _left_half_made(folder):
        shutil.rmtree(folder)  # by a make that was killed (SIGKILL): nothing could clean up then
    if folder.exists() and any(folder.iterdir()):
        raise UsageError(
            f"{folder} is not empty and holds no LeRobot environment: remove it, or pass another folder"
        )
    folder.mkdir(parents=True, exist_ok=True)
    (folder / MAKING).write_text(str(os.getpid()))
    try:
        run_child([sys.executable, "-m", "venv", str(folder)], check=True)
        pip = [str(folder / "bin" / "python"), "-m", "pip", "install", "--quiet"]
        run_child([*pip, "--no-deps", LEROBOT, *WITHOUT_DEPENDENCIES], check=True)
        run_child([*pip, *LEROBOT_DEPENDENCIES], check=True)
        _see_project_packages(folder)
        run_child(
            [str(folder / "bin" / "python"), "-c", "from lerobot.policies.act.modeling_act import ACTPolicy"],
            check=True,
            env=_offline(),
        )
    except (subprocess.CalledProcessError, OSError) as error:
        shutil.rmtree(folder, ignore_errors=True)  # a half-made environment would be taken for a made one
        raise UsageError(
            f"the LeRobot environment in {folder} could not be made ({error}): see pip's output above"
        ) from None
    except BaseException:  # SIGTERM, Ctrl-C: pip was stopped with it (subprocess.run kills its child)
        shutil.rmtree(folder, ignore_errors=True)
        raise
    (folder / MAKING).unlink()
    return folder


def _left_half_made(folder: Path) -> bool:
    """Whether ``folder`` is an environment whose making was killed before it finished."""
    try:
        pid = (folder / MAKING).read_text().strip()
    except OSError:
        return False
    return not (pid.isdigit() and alive(int(pid)))


def _see_project_packages(folder: Path) -> None:
    """The environment's ``.pth`` file naming this project's site-packages (torch, h5py, numpy)."""
    site = run_child(
        [str(folder / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    write_text_atomic(Path(site) / "pocr_bench_project.pth", sysconfig.get_paths()["purelib"] + "\n")


def _has_lerobot(folder: Path) -> bool:
    python = folder / "bin" / "python"
    check = [str(python), "-c", "from lerobot.policies.act.modeling_act import ACTPolicy"]
    return python.is_file() and run_child(check, capture_output=True, env=_offline()).returncode == 0


def export_lerobot(demos: Path, out: Path, python: str | None = None) -> dict:
    """The demo file ``demos`` as a LeRobotDataset in ``out`` (which must be empty or absent)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"{out} is not an empty folder: export into a new one")
    attrs, read = read_demos(demos)  # every array checked: a damaged file is refused before LeRobot runs
    runner = lerobot_python(python)
    if python is None:
        # The environment is shared by every checkout on the machine: it sees this one's packages
        # (it may have been made, or last pointed elsewhere, by another).
        _see_project_packages(default_lerobot_environment())
    try:
        task_text = load_task(attrs["task"]).description
    except UsageError:  # a task this installation does not define (another machine's, a plugin's)
        task_text = attrs["task"].replace("_", " ")
    repo_id = f"pocr-bench/{attrs['task']}"
    remove_stale_staging(out.parent, out.name)
    staging = staging_path(out)
    try:
        result = run_child(
            [str(runner), str(WRITER), str(demos), str(staging), repo_id, task_text],
            capture_output=True,
            text=True,
            env=_offline(),
        )
        if result.returncode != 0:
            last = (result.stderr.strip().splitlines() or [f"exit status {result.returncode}"])[-1]
            raise UsageError(f"LeRobot's writer failed on {demos}: {last}")
        if out.exists():
            out.rmdir()  # empty, checked above
        os.replace(staging, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    frames = sum(len(demo.actions) for demo in read)
    return {"out": str(out), "repo_id": repo_id, "episodes": len(read), "frames": frames, "task": task_text}


def _offline() -> dict:
    # Everything is local: LeRobot is never to reach for the Hugging Face Hub.
    return {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
