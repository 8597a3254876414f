"""``pocr-bench segcheck``: a segmenter's masks against ground truth, on a demo dataset.

Per frame: FG-ARI of the bound slots' label map against the simulator's segmentation. Per demo:
slot-binding accuracy by the paper's procedure (the demo's first frame matches ground-truth
objects to slots by IoU; every frame then checks each object is still in its slot).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..where.metrics import correctly_bound, fg_ari, frame_bindings, labels_from_masks, reference_assignment
from ..where.pipeline import WhereConfig, WherePipeline, make_segmenter

REFERENCE_IMAGES = 50


@dataclass
class Demo:
    name: str
    rgb: np.ndarray
    seg: np.ndarray
    proprio: np.ndarray
    actions: np.ndarray
    is_keyframe: np.ndarray
    object_poses: np.ndarray  # (frames, task objects, 7): privileged poses (xyz, quat xyzw) at each stored frame


DEMO_FIELDS = ("obs/rgb", "obs/seg", "obs/proprio", "actions", "is_keyframe", "frame_index", "dense/object_poses")


def read_demos(path: str | Path, max_demos: int | None = None) -> tuple[dict, list[Demo]]:
    """A demo file written by ``pocr-bench collect``, checked as it is read: its attributes, the
    demo groups' names, and every array's dtype and shape. Any problem is one line naming the
    file, the field and what was expected."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise UsageError(f"demo file {path} does not exist: collect one with `pocr-bench collect --task T --out DIR`")
    try:
        with h5py.File(path, "r") as f:
            if "data" not in f:
                _bad(path, "data", "missing: not a demo file written by `pocr-bench collect`")
            data = f["data"]
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in data.attrs.items()}
            _check_attrs(path, attrs)
            names = list(data)
            for name in names:
                if not (name.startswith("demo_") and name[5:].isdigit()):
                    _bad(path, f"data/{name}", "unexpected group: demo groups are named demo_<index>")
            names = sorted(names, key=lambda n: int(n[5:]))[:max_demos]
            demos = [_read_demo(path, data[name], name) for name in names]
    except OSError as e:
        raise UsageError(f"{path} is not a readable HDF5 demo file ({e}): collect one with `pocr-bench collect`") from None
    if not demos:
        raise UsageError(f"{path} holds no demos: collect some with `pocr-bench collect`")
    return attrs, demos


def _bad(path: Path, field: str, problem: str):
    raise UsageError(f"{path}: {field}: {problem} (collect the file again with `pocr-bench collect`)")


def _check_attrs(path: Path, attrs: dict) -> None:
    for key in ("task", "objects", "image_size"):
        if key not in attrs:
            _bad(path, f"data.attrs['{key}']", "missing")
    try:
        objects = json.loads(attrs["objects"])
    except (TypeError, ValueError):
        _bad(path, "data.attrs['objects']", f"not JSON: {str(attrs['objects'])[:40]!r}")
    if not isinstance(objects, dict) or not all(str(k).isdigit() and isinstance(v, str) for k, v in objects.items()):
        _bad(path, "data.attrs['objects']", "expected a JSON map of object ids to names")
    if "robot" not in objects.values():
        _bad(path, "data.attrs['objects']", "names no robot")


def _read_demo(path: Path, group, name: str) -> Demo:
    import numpy as np

    for key in DEMO_FIELDS:
        if key not in group:
            _bad(path, f"data/{name}/{key}", "missing")
    arrays = {key: group[key][()] for key in DEMO_FIELDS}
    rgb, seg = arrays["obs/rgb"], arrays["obs/seg"]
    frames = len(rgb)
    expected = {
        "obs/rgb": (np.uint8, (frames, None, None, 3)), "obs/seg": ("integer", (frames, rgb.shape[1:3] if rgb.ndim == 4 else None)),
        "obs/proprio": ("floating", (frames, 8)), "actions": ("floating", (frames, 8)), "is_keyframe": (np.bool_, (frames,)),
        "frame_index": ("integer", (frames,)), "dense/object_poses": ("floating", (None, None, 7)),
    }
    for key, (dtype, shape) in expected.items():
        value = arrays[key]
        kind_ok = np.issubdtype(value.dtype, np.integer) if dtype == "integer" else (
            np.issubdtype(value.dtype, np.floating) if dtype == "floating" else value.dtype == dtype)
        if not kind_ok:
            _bad(path, f"data/{name}/{key}", f"dtype {value.dtype}, expected {dtype if isinstance(dtype, str) else np.dtype(dtype)}")
        flat = []
        for part in shape:
            flat += list(part) if isinstance(part, tuple) else [part]
        if value.ndim != len(flat) or any(want is not None and got != want for got, want in zip(value.shape, flat)):
            _bad(path, f"data/{name}/{key}", f"shape {value.shape}, expected {tuple('*' if w is None else w for w in flat)}")
    if frames == 0:
        _bad(path, f"data/{name}", "holds no frames")
    poses, index = arrays["dense/object_poses"], arrays["frame_index"]
    if index.min() < 0 or index.max() >= len(poses):
        _bad(path, f"data/{name}/frame_index", f"points outside the {len(poses)} dense frames")
    return Demo(name, rgb, seg, arrays["obs/proprio"], arrays["actions"], arrays["is_keyframe"], poses[index])


def file_digest(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def background_model_for(task: str, demos: list[Demo], featurize, cache_dir: Path, key: str):
    """The task's screening model, fitted once from the demos' initial frames and cached under
    ``key`` (the descriptor's name and the demo file's digest)."""
    from ..where.screening import BackgroundModel, fit_background

    path = cache_dir / "screening" / f"{task}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"
    if path.is_file():
        try:
            return BackgroundModel.load(path), path
        except (OSError, ValueError, KeyError):
            path.unlink()  # a damaged artifact is refitted
    images = np.stack([d.rgb[0] for d in demos[:REFERENCE_IMAGES]])
    model = fit_background(images, featurize)
    model.save(path)
    return model, path


def run_segcheck(data: str | Path, where: str, max_demos: int | None = None, weights_dir=None, recorder=None) -> dict:
    """Score ``where`` on the demos; ``recorder(demo, index, rgb, seg, frame_slots, fg_ari,
    checks)`` sees every frame, with ``checks`` the per-object (best slot, assigned slot) of
    :func:`~pocr_bench.where.metrics.frame_bindings`."""
    from ..assets import cache_dir
    from ..where.features import dense_featurizer

    attrs, demos = read_demos(data, max_demos)
    task = attrs["task"]
    objects = {int(k): v for k, v in json.loads(attrs["objects"]).items()}
    robot_id = next(k for k, v in objects.items() if v == "robot")
    config = WhereConfig(segmenter=where)
    descriptor, featurize = dense_featurizer(config.feature_stride, weights_dir)
    background, background_path = (None, None)
    if config.screens:
        background, background_path = background_model_for(task, demos, featurize, cache_dir(), f"{descriptor}-{file_digest(data)}")
    segmenter = make_segmenter(config, robot_id, weights_dir)
    pipeline = WherePipeline(config, segmenter, featurize, background, demos[0].rgb[0], demos[0].seg[0])
    counted_ids = [i for i, name in objects.items() if name != "robot" or config.include_robot]

    aris, seconds = [], {}
    correct = counted = 0
    start = time.perf_counter()
    for demo in demos:
        pipeline.new_episode()
        for index, (rgb, seg) in enumerate(zip(demo.rgb, demo.seg)):
            frame = pipeline(rgb, seg)
            if index == 0:  # the paper's procedure: the demo's first frame assigns objects to slots
                assigned = reference_assignment(seg, frame.binding.masks, counted_ids)
            checks = frame_bindings(seg, frame.binding.masks, counted_ids, assigned, config.min_area)
            counted += len(checks)
            correct += correctly_bound(checks)
            ari = fg_ari(seg, labels_from_masks(frame.binding.masks))
            aris.append(ari)
            for key, value in frame.seconds.items():
                seconds.setdefault(key, []).append(value)
            if recorder is not None:
                recorder(demo.name, index, rgb, seg, frame, ari, checks)
    return {
        "task": task,
        "where": where,
        "demos": len(demos),
        "frames": len(aris),
        "fg_ari_mean": float(np.mean(aris)),
        "fg_ari_min": float(np.min(aris)),
        "binding_accuracy": correct / counted if counted else 1.0,
        "bindings_counted": counted,
        "num_slots": pipeline.num_slots,
        "descriptor": descriptor,
        "screening": config.screens,
        "screening_fit_seconds": background.fit_seconds if background is not None else None,
        "screening_artifact": str(background_path) if background_path else None,
        "ms_per_frame": {k: 1000 * float(np.mean(v)) for k, v in seconds.items()},
        "seconds": time.perf_counter() - start,
    }


def run_folder_checks(out: Path, pairs: list[tuple[str, str]], weights_dir=None) -> list[dict]:
    """Segcheck of each (task, segmenter) on a run folder's own demo files, kept in
    ``out/segcheck/`` (computed once; a damaged report is redone): the binding accuracy and FG-ARI
    of the masks its slot methods were trained and evaluated on."""
    from ..io import write_json_atomic

    reports = []
    for task, where in pairs:
        path = Path(out) / "segcheck" / f"{task}-{where}.json"
        try:
            report = json.loads(path.read_text())
        except (OSError, ValueError):
            report = run_segcheck(Path(out) / "demos" / f"{task}.h5", where, weights_dir=weights_dir)
            write_json_atomic(path, report)
        reports.append(report)
    return reports


def format_table(reports: list[dict]) -> str:
    lines = [f"{'task':32s} {'where':13s} {'frames':>6s} {'FG-ARI':>7s} {'binding acc.':>12s}"]
    for r in reports:
        lines.append(f"{r['task']:32s} {r['where']:13s} {r['frames']:6d} {r['fg_ari_mean']:7.3f} {100 * r['binding_accuracy']:11.1f}%")
    return "\n".join(lines)
