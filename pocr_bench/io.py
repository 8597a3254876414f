"""Files written so that a reader never sees half of one: staged beside the target, then renamed.

Every output of pocr-bench (demo files, caches, rows, reports, recordings, meshes) goes through
:func:`atomic_path`. The staging name ``.<name>.tmp-<pid><suffix>`` carries the writer's pid, so
:func:`remove_stale_staging` can tell the leftovers of a killed process from a live writer's.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

VERSIONED_PACKAGES = (
    "pocr-bench",
    "pybullet",
    "numpy",
    "h5py",
    "gymnasium",
    "trimesh",
    "sapien",
    "mani-skill",
)


def staging_path(path: str | os.PathLike, suffix: str = "") -> Path:
    """Where ``path`` is written before it is renamed into place. ``suffix`` keeps an extension
    that the writer insists on (``np.savez`` appends ``.npz``, ``savefig`` reads the format from it)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}{suffix}")


STAGING_ROOM = len(".") + len(".tmp-") + 7 + len(".npz")  # a pid has at most 7 digits on Linux


def unwritable_reason(path: str | os.PathLike, kind: str = "folder", subfolders: tuple = ()) -> str | None:
    """Why nothing could be written at ``path`` (``kind`` "folder" or "file"), or None: checked
    before any work, so that a bad place fails in one line rather than after hours. The path is of
    the right kind; no part of it is a symlink to nowhere; each name leaves room for its staging
    name; and the nearest existing folder it would be made in, and each of the ``subfolders`` of
    it that exist (a run's ``rows``, ``cache``, ...), takes a file."""
    path = Path(path).absolute()
    if kind == "folder" and path.exists() and not path.is_dir():
        return f"{path} is a file, not a folder"
    if kind == "file" and path.is_dir():
        return f"{path} is a folder, not a file name"
    for part in (path, *path.parents):
        if part.is_symlink() and not part.exists():
            return f"{part} is a symlink to {os.readlink(part)}, which does not exist"
    ancestor = path if kind == "folder" else path.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        return f"{ancestor} is a file, so no folder can be made under it"
    longest = os.pathconf(ancestor, "PC_NAME_MAX") - STAGING_ROOM
    for part in path.relative_to(ancestor).parts or (path.name,):
        if len(os.fsencode(part)) > longest:
            return (
                f"the name {part[:40]}... is over {longest} bytes, which leaves no room for its staging name"
            )
    places = [ancestor]
    for sub in (path / name for name in subfolders):  # the ones that exist, and every folder in them
        if sub.is_symlink() and not sub.exists():
            return f"{sub} is a symlink to {os.readlink(sub)}, which does not exist"
        if sub.exists() and not sub.is_dir():
            return f"{sub} is a file, not a folder"
        places += [Path(top) for top, _, _ in os.walk(sub)]
    for place in places:
        try:
            tempfile.TemporaryFile(dir=place).close()
        except OSError as e:
            return f"cannot write in {place} ({e.strerror or e})"
    return None


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a staging path for ``path``; when the block ends without an error it replaces
    ``path``, otherwise it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_path(path, suffix)
    try:
        yield staging
        os.replace(staging, path)
    except OSError as error:
        if error.filename is None and error.errno:  # a bare write error (a full disk): name the file
            raise OSError(error.errno, os.strerror(error.errno), str(path)) from error
        raise
    finally:
        staging.unlink(missing_ok=True)


# The largest JSON file read from elsewhere (a report's rows.json of every run is a few MiB).
JSON_LIMIT = 64 << 20


def read_json(path: str | os.PathLike, limit: int = JSON_LIMIT):
    """A JSON file that may come from elsewhere: a regular file (not a FIFO or a device) of at
    most ``limit`` bytes, nested no deeper than the parser goes. OSError where it cannot be read,
    ValueError naming the problem where it is not such a file."""
    path = Path(path)
    if not stat.S_ISREG(os.stat(path).st_mode):
        raise ValueError("not a regular file")
    with open(path, "rb") as f:
        text = f.read(limit + 1)
    if len(text) > limit:
        raise ValueError(f"larger than {limit:,} bytes")
    try:
        return json.loads(text)
    except RecursionError:
        raise ValueError("nested too deeply") from None


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as staging:
        staging.write_text(text)


def write_json_atomic(path: str | os.PathLike, payload: dict) -> None:
    # Serialised before anything is staged: an unserialisable payload writes nothing.
    write_text_atomic(path, json.dumps(payload, indent=2, default=float) + "\n")


def remove_stale_staging(folder: Path, name: str) -> list[Path]:
    """Staging files (or folders) of ``name`` left in ``folder`` by processes that died
    (SIGKILL); those of live processes are kept. Returns what was removed."""
    return [staging for staging in Path(folder).glob(f".{name}.tmp-*") if _remove_if_stale(staging)]


def remove_stale_staging_under(root: Path) -> list[Path]:
    """Every staging file or folder anywhere under ``root`` left by a process that died: what a
    worker killed in the middle of a write (a lost node, the out-of-memory killer) left behind."""
    found = sorted(Path(root).rglob(".*.tmp-*"), key=lambda p: len(p.parts))  # a folder before its files
    return [staging for staging in found if _remove_if_stale(staging)]


def _remove_if_stale(staging: Path) -> bool:
    pid = staging.name.rsplit(".tmp-", 1)[-1].split(".")[0]
    if not pid.isdigit() or alive(int(pid)) or not (staging.exists() or staging.is_symlink()):
        return False
    if staging.is_dir() and not staging.is_symlink():
        shutil.rmtree(staging, ignore_errors=True)
    else:
        staging.unlink(missing_ok=True)
    return True


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists on this machine."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def package_versions() -> dict[str, str]:
    """Versions of the installed packages that a stored result depends on."""
    from importlib.metadata import PackageNotFoundError, version  # noqa: PLC0415 (start-up: 70 ms, for provenance only)

    versions = {}
    for package in VERSIONED_PACKAGES:
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            continue
    return versions


_DIGESTS: dict[tuple[str, int, int, str], str] = {}


def file_digest(path: str | os.PathLike, algorithm: str = "sha256") -> str:
    """Hex digest of a file's content, remembered while its size and mtime stay the same (a
    checkpoint or demo file is hashed once per process, however often it is asked for)."""
    path = Path(path)
    info = path.stat()
    key = (str(path.resolve()), info.st_size, info.st_mtime_ns, algorithm)
    if key not in _DIGESTS:
        hasher = hashlib.new(algorithm)
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                hasher.update(block)
        _DIGESTS[key] = hasher.hexdigest()
    return _DIGESTS[key]
