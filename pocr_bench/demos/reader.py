"""The one reader of demo files: every attribute, group name, dtype and shape is checked as it is
read, and a problem is one line naming the file, the field and what was expected."""

from __future__ import annotations

import json
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np

from ..errors import UsageError
from ..task.spec import PLAIN_NAME


@dataclass
class Demo:
    name: str
    rgb: np.ndarray
    seg: np.ndarray
    proprio: np.ndarray
    actions: np.ndarray
    is_keyframe: np.ndarray
    object_poses: (
        np.ndarray
    )  # (frames, task objects, 7): privileged poses (xyz, quat xyzw) at each stored frame


# Deflate, the writer's filter, compresses at most about 1032:1: a dataset that declares more
# bytes than that over what it stores was not written by a collection.
MAX_DECLARED_PER_STORED = 1100
# A demo's arrays, uncompressed: the longest demo collected here holds under 2 MiB at 128², so
# 1 GiB leaves room for long episodes at 1024² and refuses a header that would exhaust memory.
MAX_DEMO_BYTES = 1 << 30

DEMO_FIELDS = (
    "obs/rgb",
    "obs/seg",
    "obs/proprio",
    "actions",
    "is_keyframe",
    "frame_index",
    "dense/object_poses",
)


class DemoFile(NamedTuple):
    """A demo file as read: its attributes and its demos, in order."""

    attrs: dict
    demos: list[Demo]


def read_demos(path: str | Path, max_demos: int | None = None) -> DemoFile:
    """A demo file written by ``pocr-bench collect``, checked as it is read: its attributes, the
    demo groups' names, and every array's dtype and shape. Any problem is one line naming the
    file, the field and what was expected."""
    path = Path(path)
    with _demo_groups(path) as (attrs, data, names):
        demos = [_read_demo(path, data[name], name) for name in names[:max_demos]]
    return DemoFile(attrs, demos)


def read_demo_attributes(path: str | Path) -> tuple[dict, int]:
    """A demo file's checked attributes and how many demos it holds, without reading the demos."""
    with _demo_groups(Path(path)) as (attrs, _, names):
        return attrs, len(names)


@contextmanager
def _demo_groups(path: Path):
    """The open file's checked attributes, its ``data`` group and the demo groups' names in order."""
    if not path.is_file():
        raise UsageError(
            f"demo file {path} does not exist: collect one with `pocr-bench collect --task T --out DIR`"
        )
    try:
        with h5py.File(path, "r") as f:
            if "data" not in f:
                _bad(path, "data", "missing: not a demo file written by `pocr-bench collect`")
            _check_stored_here(path, f, "data")
            data = f["data"]
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in data.attrs.items()}
            _check_attrs(path, attrs)
            names = list(data)
            for name in names:
                if not (name.startswith("demo_") and name[5:].isdigit()):
                    _bad(path, f"data/{name}", "unexpected group: demo groups are named demo_<index>")
            if not names:
                raise UsageError(f"{path} holds no demos: collect some with `pocr-bench collect`")
            yield attrs, data, sorted(names, key=lambda n: int(n[5:]))
    except OSError as e:
        raise UsageError(
            f"{path} is not a readable HDF5 demo file ({e}): collect one with `pocr-bench collect`"
        ) from None


def _bad(path: Path, field: str, problem: str):
    raise UsageError(f"{path}: {field}: {problem} (collect the file again with `pocr-bench collect`)")


def _check_stored_here(path: Path, group, key: str) -> None:
    """``group[key]`` (a path of one or more parts) is stored in this file: no part of it is a link
    to another object or file, and a dataset's bytes are neither in external files nor virtual."""
    here = group
    for part in key.split("/"):
        if not isinstance(here.get(part, getlink=True), h5py.HardLink):
            _bad(
                path,
                f"{here.name.rstrip('/')}/{part}".lstrip("/"),
                "a link: demo arrays are stored in the file itself",
            )
        here = here[part]
    if isinstance(here, h5py.Dataset) and (here.external or here.is_virtual):
        _bad(path, here.name.lstrip("/"), "its bytes are stored outside the file")


def _declared_bytes(path: Path, dataset) -> int:
    """The bytes ``dataset`` would take in memory, refused where its header claims more than any
    compression of what the file stores could hold."""
    declared = int(dataset.size) * dataset.dtype.itemsize
    stored = dataset.id.get_storage_size()
    if declared > MAX_DECLARED_PER_STORED * max(stored, 1) and declared > 1 << 20:
        _bad(
            path,
            dataset.name.lstrip("/"),
            f"shape {dataset.shape} declares {declared:,} bytes over {stored:,} stored: "
            "more than its compression can hold",
        )
    return declared


def _check_attrs(path: Path, attrs: dict) -> None:
    for key in ("task", "objects", "image_size"):
        if key not in attrs:
            _bad(path, f"data.attrs['{key}']", "missing")
    task = attrs["task"]
    # The name makes file names (recordings, screening models): a path in it would write elsewhere.
    if not isinstance(task, str) or not PLAIN_NAME.fullmatch(task) or ".." in task or len(task) > 100:
        _bad(path, "data.attrs['task']", f"{str(task)[:60]!r} is not a task name (letters, digits, _ . -)")
    try:
        objects = json.loads(attrs["objects"])
    except (TypeError, ValueError):
        _bad(path, "data.attrs['objects']", f"not JSON: {str(attrs['objects'])[:40]!r}")
    if not isinstance(objects, dict) or not all(
        str(k).isdigit() and isinstance(v, str) for k, v in objects.items()
    ):
        _bad(path, "data.attrs['objects']", "expected a JSON map of object ids to names")
    if "robot" not in objects.values():
        _bad(path, "data.attrs['objects']", "names no robot")


def _read_demo(path: Path, group, name: str) -> Demo:
    for key in DEMO_FIELDS:
        if key not in group:
            _bad(path, f"data/{name}/{key}", "missing")
        _check_stored_here(path, group, key)
        if not isinstance(group[key], h5py.Dataset):
            _bad(path, f"data/{name}/{key}", "a group, expected an array")
    declared = sum(_declared_bytes(path, group[key]) for key in DEMO_FIELDS)
    if declared > MAX_DEMO_BYTES:
        _bad(
            path,
            f"data/{name}",
            f"declares {declared:,} bytes of arrays, over the {MAX_DEMO_BYTES:,} a demo may hold",
        )
    arrays = {key: group[key][()] for key in DEMO_FIELDS}
    rgb, seg = arrays["obs/rgb"], arrays["obs/seg"]
    frames = len(rgb)
    expected = {
        "obs/rgb": (np.uint8, (frames, None, None, 3)),
        "obs/seg": ("integer", (frames, rgb.shape[1:3] if rgb.ndim == 4 else None)),
        "obs/proprio": ("floating", (frames, 8)),
        "actions": ("floating", (frames, 8)),
        "is_keyframe": (np.bool_, (frames,)),
        "frame_index": ("integer", (frames,)),
        "dense/object_poses": ("floating", (None, None, 7)),
    }
    for key, (dtype, shape) in expected.items():
        value = arrays[key]
        kind_ok = (
            np.issubdtype(value.dtype, np.integer)
            if dtype == "integer"
            else (np.issubdtype(value.dtype, np.floating) if dtype == "floating" else value.dtype == dtype)
        )
        if not kind_ok:
            _bad(
                path,
                f"data/{name}/{key}",
                f"dtype {value.dtype}, expected {dtype if isinstance(dtype, str) else np.dtype(dtype)}",
            )
        flat = []
        for part in shape:
            flat += list(part) if isinstance(part, tuple) else [part]
        if value.ndim != len(flat) or any(
            want is not None and got != want for got, want in zip(value.shape, flat)
        ):
            _bad(
                path,
                f"data/{name}/{key}",
                f"shape {value.shape}, expected {tuple('*' if w is None else w for w in flat)}",
            )
    if frames == 0:
        _bad(path, f"data/{name}", "holds no frames")
    poses, index = arrays["dense/object_poses"], arrays["frame_index"]
    if index.min() < 0 or index.max() >= len(poses):
        _bad(path, f"data/{name}/frame_index", f"points outside the {len(poses)} dense frames")
    return Demo(name, rgb, seg, arrays["obs/proprio"], arrays["actions"], arrays["is_keyframe"], poses[index])
