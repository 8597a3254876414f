"""Task files: schema, loading, inheritance (``extends``) and validation.

A task file is data: objects, spawn regions, variations, success conditions drawn from a small
vocabulary, and expert waypoints relative to object or link frames. Every problem is reported as
one :class:`TaskFileError` naming the file and the field. This module imports no simulator and
no torch, so ``pocr-bench tasks`` stays fast.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import re
import sys

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..errors import UsageError
from ..registry import plugins

Range = tuple[float, float]

# Plausible values: a task file outside them describes no tabletop scene (and would crash or
# silently change the simulation), so it fails naming the field.
WORKSPACE_M = (-2.0, 2.0)  # spawn positions
ANGLE_DEG = (-360.0, 360.0)
ASSET_SIZE_M = (1e-4, 2.0)  # asset lengths and masses (kg) alike
ASSET_ANGLE_DEG = (1e-3, 360.0)  # asset parameters given in degrees

CONDITIONS: dict[str, dict[str, type]] = {
    # name: {argument: type}; every argument is required.
    "grasped": {"object": str},
    "nothing_grasped": {},
    "lifted": {"object": str, "height": float},
    "inside": {"object": str, "region": str},
    "joint_at": {"object": str, "joint": str, "target_deg": float, "tolerance_deg": float},
    # RLBench's JointCondition: the joint has moved more than this from where the task file starts it.
    "joint_moved": {"object": str, "joint": str, "more_than_rad": float},
    "poured": {"region": str, "at_least": int},
}
CONDITION_RANGES: dict[str, tuple[float, float]] = {
    "height": (1e-3, 1.0),
    "target_deg": (-360.0, 360.0),
    "tolerance_deg": (1e-3, 180.0),
    "more_than_rad": (1e-3, 2 * math.pi),
    "at_least": (1, 1000),
}


# A task's name is a file name's stem (demo files, rows, recordings): nothing that leaves a folder.
PLAIN_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


class TaskFileError(UsageError):
    def __init__(self, path: Path | str, field_name: str, problem: str):
        super().__init__(f"{path}: {field_name}: {problem}")
        self.path, self.field, self.problem = str(path), field_name, problem


@dataclass(frozen=True)
class Spawn:
    x: Range
    y: Range
    yaw_deg: Range = (0.0, 0.0)


@dataclass(frozen=True)
class Placement:
    """Where the whole task goes: one pose drawn for the task's frame, as RLBench places a task's
    base with every object below it; the objects' spawns are then in that frame."""

    x: Range = (0.0, 0.0)
    y: Range = (0.0, 0.0)
    yaw_deg: Range = (0.0, 0.0)


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    asset: str
    color: tuple[float, float, float, float]
    spawn: Spawn
    params: dict[str, Any] = field(default_factory=dict)
    joints: dict[str, Range] = field(default_factory=dict)
    friction: float = 1.0


@dataclass(frozen=True)
class Condition:
    kind: str
    args: dict[str, Any]

    def describe(self) -> str:
        inner = ", ".join(f"{k}={v}" for k, v in self.args.items())
        return f"{self.kind}({inner})"


@dataclass(frozen=True)
class Waypoint:
    name: str
    frame: str
    xyz: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]
    gripper_open: bool
    rotation_frame: str
    yaw_symmetric: bool = False


@dataclass(frozen=True)
class Pouring:
    source: str
    spout: str
    target: str
    min_tilt_deg: float = 35.0
    drops: int = 8
    interval_s: float = 0.12
    drop_radius: float = 0.006


@dataclass(frozen=True)
class ColorPalette:
    object: str
    colors: tuple[tuple[float, float, float, float], ...]


@dataclass(frozen=True)
class TaskSpec:
    name: str
    path: Path
    description: str
    randomization: str
    success_text: str
    max_keyframes: int
    min_clearance: float
    objects: tuple[ObjectSpec, ...]
    success: tuple[Condition, ...]
    expert: tuple[Waypoint, ...]
    color_palettes: tuple[ColorPalette, ...] = ()
    shuffle_groups: tuple[tuple[str, ...], ...] = ()
    pouring: Pouring | None = None
    placement: Placement = Placement()
    # The smallest distance between two objects' origins (RLBench's ``min_distance``), besides
    # ``min_clearance`` between their footprints.
    min_distance: float = 0.0
    extends: str | None = None
    # The task whose policies this one tests for generalisation (``generalises = "pick_up_cup"``):
    # a run trained on that task is evaluated on this one too.
    generalises: str | None = None

    def object(self, name: str) -> ObjectSpec:
        for spec in self.objects:
            if spec.name == name:
                return spec
        raise KeyError(name)

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]


# TaskSpec's fields that tasks before them did without, with the value that means "not used".
ADDED_LATER = {"placement": asdict(Placement()), "min_distance": 0.0}


# ----------------------------------------------------------------------------- lookup


def tasks_dir() -> Path:
    env = os.environ.get("POCR_TASKS_DIR")
    path = Path(env) if env else Path(__file__).resolve().parents[2] / "tasks"
    if not path.is_dir():
        source = f"POCR_TASKS_DIR={env}" if env else "the package's tasks folder"
        raise UsageError(
            f"{source}: {path} is not a folder of task files: point POCR_TASKS_DIR at one (or unset it)"
        )
    return path


def task_names() -> list[str]:
    return sorted([*(p.stem for p in tasks_dir().glob("*.toml")), *plugin_task_files()])


@functools.cache
def plugin_task_files() -> dict[str, Path]:
    """The installed plugins' task files by name that load; one that does not (its syntax, an
    unknown asset, ...) is named in a warning and left out, so the other tasks still work."""
    found: dict[str, Path] = {}
    for name, path in _plugin_task_candidates().items():
        try:
            load_task(path)
        except UsageError as error:
            print(f"pocr-bench: warning: a plugin's task file left out: {error}", file=sys.stderr)
            continue
        found[name] = path
    return found


@functools.cache
def _plugin_task_candidates() -> dict[str, Path]:
    """The installed plugins' task files by name (``registry.plugins``), before they are loaded;
    one named like a task of ``tasks/`` (or of a plugin before it) is named in a warning and left
    out. A task file's ``extends`` is resolved among these."""
    taken = {p.stem for p in tasks_dir().glob("*.toml")}
    found: dict[str, Path] = {}
    for plugin in plugins():
        for path in sorted(plugin.tasks.glob("*.toml")) if plugin.tasks else ():
            if path.stem in taken or path.stem in found:
                print(
                    f"pocr-bench: warning: plugin {plugin.name} ({plugin.label}): its task {path.stem!r} "
                    "clashes with one already defined; left out",
                    file=sys.stderr,
                )
                continue
            found[path.stem] = path
    return found


def generalisation_variant(task: str) -> str | None:
    """The task in ``tasks/`` that declares itself a generalisation test of ``task``, if any."""
    # The files' own tables suffice (``generalises`` is never inherited): validating every task
    # file here would build its assets, about a second per run.
    variants = [
        name for name in task_names() if _read_toml(resolve_task_path(name)).get("generalises") == task
    ]
    if len(variants) > 1:
        raise UsageError(
            f"tasks {', '.join(variants)} all declare `generalises = {task!r}`: "
            "a task has at most one generalisation variant"
        )
    return variants[0] if variants else None


def resolve_task_path(task: str | os.PathLike) -> Path:
    """A task name from ``tasks/`` or a path to a ``.toml`` file."""
    text = str(task)
    if text.endswith(".toml") or os.sep in text:
        path = Path(text)
        if not path.is_file():
            raise UsageError(
                f"task file {path} does not exist: pass an existing .toml file or a name from {tasks_dir()}"
            )
        return path
    path = tasks_dir() / f"{text}.toml"
    if not path.is_file() and text in _plugin_task_candidates():
        return _plugin_task_candidates()[text]
    if not path.is_file():
        raise UsageError(
            f"unknown task {text!r}: choose one of {', '.join(task_names())} or pass a path to a .toml file"
        )
    return path


def load_task(task: str | os.PathLike | TaskSpec) -> TaskSpec:
    if isinstance(task, TaskSpec):
        return task
    path = resolve_task_path(task)
    return _validate(path, _load_raw(path, chain=()))


def task_dict(task: str | os.PathLike | TaskSpec) -> dict:
    """The task as parsed (inherited fields included), without where its file lies: what a
    run's hash and a demo file's digest name."""
    spec = asdict(load_task(task))
    spec.pop("path")
    # Fields added later are named only where a task uses them, so a task file that does not
    # keeps the hashes of its runs and the digests of its demos.
    for key, unused in ADDED_LATER.items():
        if spec[key] == unused:
            del spec[key]
    return spec


def task_digest(task: str | os.PathLike | TaskSpec) -> str:
    """A digest of :func:`task_dict`: a demo file names it, so demos collected before an edit of
    the task file are never reused after it."""
    return hashlib.sha256(json.dumps(task_dict(task), sort_keys=True, default=str).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------- raw TOML + extends


def _read_toml(path: Path) -> dict:
    """A task file's own table, before inheritance; unreadable or malformed files are one line."""
    try:
        with open(path, "rb") as f:
            raw = tomllib.loads(f.read().decode("utf-8"))
    except UnicodeDecodeError as e:
        raise TaskFileError(
            path, "encoding", f"not UTF-8 text (byte {e.start}): save the file as UTF-8"
        ) from None
    except OSError as e:
        raise TaskFileError(
            path, "file", f"cannot be read ({e.strerror or e}): check its permissions"
        ) from None
    except tomllib.TOMLDecodeError as e:
        raise TaskFileError(path, "syntax", str(e)) from None
    return raw


def _load_raw(path: Path, chain: tuple[Path, ...]) -> dict:
    if path.resolve() in chain:
        raise TaskFileError(path, "extends", "circular inheritance")
    raw = _read_toml(path)
    base_name = raw.get("extends")
    if base_name is None:
        return raw
    if not isinstance(base_name, str):
        raise TaskFileError(path, "extends", "expected the name of a task file")
    file_name = base_name if base_name.endswith(".toml") else f"{base_name}.toml"
    base_path = path.parent / file_name
    if not base_path.is_file() and (tasks_dir() / file_name).is_file():
        base_path = tasks_dir() / file_name  # a task elsewhere (a plugin's) extending one of tasks/
    if not base_path.is_file():
        raise TaskFileError(
            path, "extends", f"base task {base_name!r} not found beside the file or in tasks/"
        )
    try:
        base = _load_raw(base_path, chain + (path.resolve(),))
        # Validated on its own first, so a broken base is reported as the base's problem.
        if base.get("extends") is None:
            _validate(base_path, base)
    except TaskFileError as e:
        raise TaskFileError(path, "extends", f"its base is broken: {e}") from None
    return _merge(base, raw)


def _merge(base: dict, child: dict) -> dict:
    """The child overrides scalars and tables; objects (by name) and variations are added to the base's."""
    merged = {
        k: v for k, v in base.items() if k not in ("extends", "generalises")
    }  # a variant's role is its own
    for key, value in child.items():
        if key == "objects" and isinstance(value, list):
            names = {o.get("name") for o in value if isinstance(o, dict)}
            merged["objects"] = [o for o in base.get("objects", []) if o.get("name") not in names] + value
        elif key == "variations" and isinstance(value, list):
            merged["variations"] = list(base.get("variations", [])) + value
        else:
            merged[key] = value
    return merged


# ----------------------------------------------------------------------------- validation


class _Reader:
    """Typed access to a TOML table that reports the dotted field name on any problem."""

    def __init__(self, path: Path, table: Any, where: str):
        self.path, self.where = path, where
        if not isinstance(table, dict):
            self.fail("", "expected a table")
        self.table = table
        self.used: set[str] = set()

    def field(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, key: str, problem: str):
        raise TaskFileError(self.path, self.field(key) if key else self.where or "(top level)", problem)

    def _raw(self, key: str, default: Any) -> tuple[bool, Any]:
        """(found, value): the field's value, or the default when it may be left out."""
        self.used.add(key)
        if key in self.table:
            return True, self.table[key]
        if default is ...:
            self.fail(key, "missing required field")
        return False, default

    def get(self, key: str, kind: type, default: Any = ..., within: Range | None = None) -> Any:
        """The field as ``kind``; numbers must be finite and, with ``within``, in that closed range."""
        found, value = self._raw(key, default)
        if not found:
            return value
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            self.fail(key, f"expected {kind.__name__}, got {type(value).__name__} {value!r}")
        if kind in (int, float):
            self.check_number(key, value, within)
        return value

    def check_number(self, key: str, value: float, within: Range | None = None) -> None:
        if not math.isfinite(value):
            self.fail(key, f"expected a finite number, got {value!r}")
        if within is not None and not within[0] <= value <= within[1]:
            self.fail(key, f"{value!r} is outside the plausible range [{within[0]:g}, {within[1]:g}]")

    def numbers(
        self, key: str, length: int, default: Any = ..., within: Range | None = None
    ) -> tuple[float, ...]:
        value = self.get(key, list, default)
        if value is default and default is not ...:
            return default
        if len(value) != length or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
        ):
            self.fail(key, f"expected a list of {length} numbers, got {value!r}")
        for v in value:
            self.check_number(key, v, within)
        return tuple(float(v) for v in value)

    def range(self, key: str, default: Any = ..., within: Range | None = None) -> Range:
        found, value = self._raw(key, default)
        if not found:
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            self.check_number(key, value, within)
            return (float(value), float(value))
        low, high = self.numbers(key, 2, within=within)
        if low > high:
            self.fail(key, f"range minimum {low} exceeds maximum {high}")
        return (low, high)

    def done(self):
        unknown = sorted(set(self.table) - self.used)
        if unknown:
            self.fail(unknown[0], "unknown field")


def _color(reader: _Reader, key: str, default=...) -> tuple[float, float, float, float]:
    value = reader.get(key, list, default)
    if value is default and default is not ...:
        return default
    if len(value) not in (3, 4) or not all(isinstance(v, (int, float)) and 0 <= v <= 1 for v in value):
        reader.fail(key, f"expected an RGB(A) colour of numbers in [0, 1], got {value!r}")
    return tuple(float(v) for v in value) + ((1.0,) if len(value) == 3 else ())


def _placement(r: _Reader, path: Path) -> Placement:
    """The ``[placement]`` of the whole task; without one the task's frame is the world's."""
    table = r.get("placement", dict, None)
    if table is None:
        return Placement()
    p = _Reader(path, table, "placement")
    placement = Placement(
        p.range("x", within=WORKSPACE_M),
        p.range("y", within=WORKSPACE_M),
        p.range("yaw_deg", (0.0, 0.0), within=ANGLE_DEG),
    )
    p.done()
    return placement


def _objects(path: Path, raw: list) -> tuple[ObjectSpec, ...]:
    specs, seen = [], set()
    for i, table in enumerate(raw):
        r = _Reader(path, table, f"objects[{i}]")
        name = r.get("name", str)
        if name in seen or name in ("robot", "world"):
            r.fail("name", f"object name {name!r} is reserved or used twice")
        seen.add(name)
        asset, params = _asset_params(r)
        spawn_reader = _Reader(path, r.get("spawn", dict), f"objects[{i}].spawn")
        spawn = Spawn(
            spawn_reader.range("x", within=WORKSPACE_M),
            spawn_reader.range("y", within=WORKSPACE_M),
            spawn_reader.range("yaw_deg", (0.0, 0.0), within=ANGLE_DEG),
        )
        spawn_reader.done()
        joints_reader = _Reader(path, r.get("joints", dict, {}), f"objects[{i}].joints")
        joints = {
            key: joints_reader.range(key, within=(-2 * math.pi, 2 * math.pi))
            for key in list(joints_reader.table)
        }
        joints_reader.done()
        friction = r.get("friction", float, 1.0, within=(0.0, 10.0))
        spec = ObjectSpec(
            name, asset, _color(r, "color", (0.6, 0.6, 0.6, 1.0)), spawn, params, joints, friction
        )
        r.done()
        try:
            model = _model_of(spec)
        except (ValueError, ArithmeticError, RuntimeError) as e:
            r.fail("params", f"asset {asset!r} cannot be built from these parameters ({e})")
        for joint in joints:
            if joint not in model.joint_names:
                joints_reader.fail(
                    joint, f"asset {asset!r} has no joint {joint!r}; joints: {model.joint_names or 'none'}"
                )
        specs.append(spec)
    return tuple(specs)


def _asset_params(r: "_Reader") -> tuple[str, dict]:
    """An object's asset and its parameters, each checked against what the asset takes."""
    from ..assets import GENERATORS, parameters_of  # noqa: PLC0415 (start-up: task names and paths need no trimesh)

    asset = r.get("asset", str)
    if asset not in GENERATORS:
        r.fail("asset", f"unknown asset {asset!r}; known: {', '.join(sorted(GENERATORS))}")
    params = r.get("params", dict, {})
    allowed = parameters_of(asset)
    for key, value in params.items():
        if key not in allowed:
            r.fail(f"params.{key}", f"unknown parameter of asset {asset!r}; known: {', '.join(allowed)}")
        expected = allowed[key]
        if isinstance(expected, tuple):
            if not (
                isinstance(value, list)
                and len(value) == len(expected)
                and all(isinstance(v, (int, float)) for v in value)
            ):
                r.fail(f"params.{key}", f"expected a list of {len(expected)} numbers")
            params[key] = tuple(float(v) for v in value)
        elif not isinstance(value, (int, float)) or isinstance(value, bool):
            r.fail(f"params.{key}", f"expected a number, got {value!r}")
        for number in params[key] if isinstance(params[key], tuple) else (value,):
            r.check_number(f"params.{key}", number, ASSET_ANGLE_DEG if "deg" in key else ASSET_SIZE_M)
    return asset, params


def _model_of(spec: ObjectSpec):
    from ..assets import build_asset  # noqa: PLC0415 (start-up: task names and paths need no trimesh)

    return build_asset(spec.asset, spec.color, spec.params)


def _check_reference(reader: _Reader, key: str, reference: str, objects: dict[str, ObjectSpec], kind: str):
    """``kind`` is 'object', 'frame' (object or object/link), 'region' or 'point'."""
    if kind == "frame" and reference == "world":
        return
    name, _, sub = reference.partition("/")
    if name not in objects:
        reader.fail(key, f"refers to unknown object {name!r}; objects: {', '.join(objects)}")
    if kind == "object":
        if sub:
            reader.fail(key, f"expected an object name, got {reference!r}")
        return
    model = _model_of(objects[name])
    names = {"frame": model.link_names, "region": list(model.regions), "point": list(model.points)}[kind]
    if kind == "frame" and not sub:
        return
    if sub not in names:
        reader.fail(
            key, f"{objects[name].asset!r} has no {kind} {sub!r}; it has: {', '.join(names) or 'none'}"
        )


def _variations(r: _Reader, path: Path, by_name: dict):
    """The ``[[variations]]``: colour palettes and position-shuffle groups."""
    palettes, shuffles = [], []
    for i, table in enumerate(r.get("variations", list, [])):
        v = _Reader(path, table, f"variations[{i}]")
        if len(table) != 1:
            v.fail("", "each variation is a table with exactly one of: color_palette, shuffle_positions")
        if "color_palette" in table:
            p = _Reader(path, v.get("color_palette", dict), f"variations[{i}].color_palette")
            target = p.get("object", str)
            _check_reference(p, "object", target, by_name, "object")
            colors = p.get("colors", list)
            if not colors:
                p.fail("colors", "needs at least one colour")
            parsed = tuple(
                _color(_Reader(path, {"c": c}, f"variations[{i}].color_palette.colors[{k}]"), "c")
                for k, c in enumerate(colors)
            )
            p.done()
            palettes.append(ColorPalette(target, parsed))
        elif "shuffle_positions" in table:
            p = _Reader(path, v.get("shuffle_positions", dict), f"variations[{i}].shuffle_positions")
            group = p.get("objects", list)
            for k, o in enumerate(group):
                _check_reference(p, f"objects[{k}]", str(o), by_name, "object")
            p.done()
            shuffles.append(tuple(group))
        else:
            v.fail(next(iter(table)), "unknown variation; expected color_palette or shuffle_positions")
    return palettes, shuffles


def _conditions(r: _Reader, path: Path, by_name: dict):
    """The ``[[success]]`` conditions, each one of the vocabulary with its arguments checked."""
    conditions = []
    for i, table in enumerate(r.get("success", list)):
        c = _Reader(path, table, f"success[{i}]")
        if len(table) != 1 or next(iter(table)) not in CONDITIONS:
            c.fail(next(iter(table), ""), f"each condition is one of: {', '.join(CONDITIONS)}")
        kind = next(iter(table))
        a = _Reader(path, c.get(kind, dict), f"success[{i}].{kind}")
        args = {
            key: a.get(key, typ, within=CONDITION_RANGES.get(key)) for key, typ in CONDITIONS[kind].items()
        }
        a.done()
        if "object" in args:
            _check_reference(a, "object", args["object"], by_name, "object")
        if "region" in args:
            _check_reference(a, "region", args["region"], by_name, "region")
        if "joint" in args:
            _check_reference(a, "joint", f"{args['object']}/{args['joint']}", by_name, "frame")
        if kind == "joint_moved":
            start = by_name[args["object"]].joints.get(args["joint"], (0.0, 0.0))
            if start[0] != start[1]:
                a.fail(
                    "joint",
                    "joint_moved measures from one start: give the joint one start value, not a range",
                )
        conditions.append(Condition(kind, args))
    return conditions


def _waypoints(r: _Reader, path: Path, by_name: dict):
    """The ``[[expert]]`` waypoints, their frames checked against the objects."""
    waypoints = []
    for i, table in enumerate(r.get("expert", list)):
        w = _Reader(path, table, f"expert[{i}]")
        frame = w.get("frame", str)
        _check_reference(w, "frame", frame, by_name, "frame")
        rotation_frame = w.get("rotation_frame", str, frame)
        _check_reference(w, "rotation_frame", rotation_frame, by_name, "frame")
        gripper = w.get("gripper", str)
        if gripper not in ("open", "closed"):
            w.fail("gripper", f"expected 'open' or 'closed', got {gripper!r}")
        waypoints.append(
            Waypoint(
                w.get("name", str, f"waypoint_{i}"),
                frame,
                w.numbers("xyz", 3, within=WORKSPACE_M),
                w.numbers("rpy_deg", 3, (180.0, 0.0, 0.0), within=ANGLE_DEG),
                gripper == "open",
                rotation_frame,
                w.get("yaw_symmetric", bool, False),
            )
        )
        w.done()
    return waypoints


def _pouring(r: _Reader, path: Path, raw: dict, by_name: dict):
    """The ``[pouring]`` table, if the task has one."""
    pouring = None
    if "pouring" in raw:
        p = _Reader(path, r.get("pouring", dict), "pouring")
        source = p.get("source", str)
        _check_reference(p, "source", source, by_name, "object")
        spout = p.get("spout", str)
        _check_reference(p, "spout", f"{source}/{spout}", by_name, "point")
        target = p.get("target", str)
        _check_reference(p, "target", target, by_name, "region")
        pouring = Pouring(
            source,
            spout,
            target,
            p.get("min_tilt_deg", float, 35.0, within=(0.0, 180.0)),
            p.get("drops", int, 8, within=(1, 100)),
            p.get("interval_s", float, 0.12, within=(1e-3, 10.0)),
            p.get("drop_radius", float, 0.006, within=(1e-4, 0.1)),
        )
        p.done()
    return pouring


def _validate(path: Path, raw: dict) -> TaskSpec:
    r = _Reader(path, raw, "")
    r.get("extends", str, None)
    generalises = r.get("generalises", str, None)
    name = r.get("name", str)
    if not PLAIN_NAME.fullmatch(name) or ".." in name:
        r.fail(
            "name",
            f"{name!r} is not a plain name (letters, digits, '_', '-', '.'): it names the demo file and rows",
        )
    description = r.get("description", str)
    randomization = r.get("randomization", str)
    success_text = r.get("success_text", str)
    max_keyframes = r.get("max_keyframes", int, 12, within=(1, 100))
    min_clearance = r.get("min_clearance", float, 0.02, within=(0.0, 0.5))
    min_distance = r.get("min_distance", float, 0.0, within=(0.0, 1.0))
    placement = _placement(r, path)
    objects = _objects(path, r.get("objects", list))
    by_name = {o.name: o for o in objects}
    if not objects:
        r.fail("objects", "a task needs at least one object")

    palettes, shuffles = _variations(r, path, by_name)
    conditions = _conditions(r, path, by_name)
    if not conditions:
        r.fail("success", "a task needs at least one success condition")
    waypoints = _waypoints(r, path, by_name)
    if not waypoints:
        r.fail("expert", "a task needs expert waypoints")
    if len(waypoints) > max_keyframes:
        r.fail("max_keyframes", f"{max_keyframes} is fewer than the expert's {len(waypoints)} waypoints")
    pouring = _pouring(r, path, raw, by_name)
    if any(c.kind == "poured" for c in conditions) and pouring is None:
        r.fail("pouring", "a 'poured' condition needs a [pouring] table")
    r.done()
    return TaskSpec(
        name,
        path,
        description,
        randomization,
        success_text,
        max_keyframes,
        min_clearance,
        objects,
        tuple(conditions),
        tuple(waypoints),
        tuple(palettes),
        tuple(shuffles),
        pouring,
        placement,
        min_distance,
        raw.get("extends"),
        generalises,
    )
