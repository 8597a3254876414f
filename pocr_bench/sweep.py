"""The runner: tasks x methods x seeds -> demos, encodings, training, rollouts, result rows.

Every stage is cached: demos per task (atomic HDF5), slot and flat encodings (content-keyed
cache), and one JSON row per run, written atomically when the run finishes. A runner killed at
any point and started again with the same arguments skips the finished rows and redoes only the
unfinished run, so nothing is lost or counted twice.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from .errors import UsageError
from .methods import Method, get_method

GENERALISATION = {"pick_up_cup": "pick_up_cup_novel_distractors"}


@dataclass(frozen=True)
class Preset:
    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    demos: int
    steps: int
    eval_every: int
    eval_episodes: int
    image_size: int = 128


PRESETS = {
    "smoke": Preset(("pick_up_cup",), ("pocr/gt-effnet", "effnet", "pocr/sam-liv"), (0,), demos=4, steps=120, eval_every=60, eval_episodes=2),
    "default": Preset(
        ("pick_up_cup", "close_box"),
        ("pocr/gt-effnet", "pocr/felzenszwalb-effnet", "effnet", "pocr/sam-liv", "liv"),
        (0, 1), demos=20, steps=1000, eval_every=500, eval_episodes=8,
    ),
    "paper": Preset(
        ("pick_up_cup", "put_rubbish_in_bin", "stack_wine", "phone_on_base", "water_plants", "close_box", "close_laptop_lid"),
        ("pocr/sam-liv", "pocr/sam-r3m", "pocr/sam-imagenet", "pocr/sam-none", "pocr/sam-liv/centroid", "pocr/sam-liv/no-loc",
         "pocr/sam-liv/no-screen", "pocr/gt-liv", "liv", "r3m", "imagenet"),
        (0, 1, 2), demos=100, steps=250_000, eval_every=25_000, eval_episodes=100,
    ),
}


def config_hash(preset: Preset, task: str, method: Method, seed: int) -> str:
    text = json.dumps({"preset": asdict(preset), "task": task, "method": asdict(method), "seed": seed}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def row_path(out: Path, task: str, method: str, seed: int) -> Path:
    return out / "rows" / f"{task}__{method.replace('/', '_')}__seed{seed}.json"


def missing_weights(method: Method, weights_dir=None) -> list[str]:
    from .what import weights

    missing = []
    for name in method.weights():
        for path in weights.paths(name, weights_dir):
            if not path.is_file():
                missing.append(f"{path} ({weights.how_to_get(name, path)})")
                break
    return missing


def ensure_demos(task: str, preset: Preset, out: Path) -> Path:
    from .demos.dataset import collect

    path = out / "demos" / f"{task}.h5"
    if not path.is_file():
        collect(task, preset.demos, seed=0, out_dir=path.parent, image_size=preset.image_size, progress=False)
    return path


def run_one(preset: Preset, task: str, method_name: str, seed: int, out: Path, weights_dir=None) -> dict:
    """Train and evaluate one (task, method, seed); returns the result row (also written to disk)."""
    import numpy as np
    import torch

    from . import make_env
    from .demos.dataset import package_versions, write_json_atomic
    from .evaluate import Observer, evaluation_seeds, rollout_success
    from .segcheck import read_demos
    from .slots import FlatDataset, SlotConfig, SlotDataset, SlotRepresentation
    from .train import TrainConfig, slot_inputs, train
    from .where.pipeline import WhereConfig

    method = get_method(method_name)
    row = {
        "task": task, "method": method.name, "seed": seed, "preset": asdict(preset), "config_hash": config_hash(preset, task, method, seed),
        "versions": package_versions() | {"torch": torch.__version__}, "commit": git_commit(),
    }
    missing = missing_weights(method, weights_dir)
    if missing:
        row |= {"status": "skipped", "reason": f"weights missing: {missing[0]}"}
        write_json_atomic(row_path(out, task, method.name, seed), row)
        return row

    timings = {}
    start = time.perf_counter()
    data = ensure_demos(task, preset, out)
    timings["demos_s"] = time.perf_counter() - start
    _, demos = read_demos(data)
    proprio = np.concatenate([d.proprio for d in demos])
    actions = np.concatenate([d.actions for d in demos])

    start = time.perf_counter()
    cache = out / "cache"
    if method.representation == "slots":
        slot_config = SlotConfig(WhereConfig(method.where, screening=method.screening), method.what, method.location)
        dataset = SlotDataset(data, slot_config, cache, weights_dir)
        arrays = dataset.load()
        inputs = slot_inputs(arrays["embeddings"], arrays["locations"], arrays["valid"])
        representation = SlotRepresentation.from_demos(data, slot_config, weights_dir, dataset.digest)
        observer = Observer(method, representation=representation)
    else:
        from .what import build_encoder

        inputs = FlatDataset(data, method.what, cache, weights_dir).load()["features"]
        observer = Observer(method, encoder=build_encoder(method.what, weights_dir))
    timings["encode_s"] = time.perf_counter() - start

    envs = {name: make_env(name, image_size=preset.image_size) for name in [task] + ([GENERALISATION[task]] if task in GENERALISATION else [])}
    seeds = evaluation_seeds(preset.eval_episodes)
    novel_curve = []

    def evaluate(policy):
        success = rollout_success(envs[task], policy, observer, seeds)
        if task in GENERALISATION:
            novel_curve.append(rollout_success(envs[GENERALISATION[task]], policy, observer, seeds))
        return success

    if os.environ.get("POCR_WORKER"):  # parallel workers share the cores: one thread each
        torch.set_num_threads(1)
    _, result = train(method.policy, inputs, proprio, actions, TrainConfig(preset.steps, eval_every=preset.eval_every, seed=seed), evaluate)
    for env in envs.values():
        env.close()
    timings["train_eval_s"] = result.seconds
    row |= {
        "status": "done",
        "curve": result.curve,
        "max_success": result.max_success,
        "final_success": result.final_success,
        "final_loss": float(np.mean(result.losses[-20:])),
        "timings": timings,
        "frames": int(len(actions)),
    }
    if task in GENERALISATION:
        row |= {"novel_task": GENERALISATION[task], "novel_curve": novel_curve, "novel_max_success": max(novel_curve), "novel_final_success": novel_curve[-1]}
    write_json_atomic(row_path(out, task, method.name, seed), row)
    return row


def _worker(args):
    os.environ["POCR_WORKER"] = "1"
    return run_one(*args)


def run_sweep(preset_name: str, tasks=None, methods=None, seeds=None, out=None, workers: int = 1, weights_dir=None, progress: bool = True) -> list[dict]:
    from tqdm import tqdm

    if preset_name not in PRESETS:
        raise UsageError(f"unknown preset {preset_name!r}: choose one of {', '.join(PRESETS)}")
    preset = PRESETS[preset_name]
    preset = replace(preset, tasks=tuple(tasks or preset.tasks), methods=tuple(methods or preset.methods), seeds=tuple(preset.seeds if seeds is None else seeds))
    from .taskspec import load_task

    for task in preset.tasks:
        load_task(task)
    for name in preset.methods:
        get_method(name)
    out = Path(out or f"runs/{preset_name}")
    jobs, rows = [], []
    for task in preset.tasks:
        for name in preset.methods:
            for seed in preset.seeds:
                path = row_path(out, task, name, seed)
                if path.is_file():
                    row = json.loads(path.read_text())
                    if row.get("config_hash") == config_hash(preset, task, get_method(name), seed):
                        rows.append(row)
                        continue
                jobs.append((preset, task, name, seed, out, weights_dir))
    # Demos first, once per task, so parallel workers never collect the same file twice.
    for task in {job[1] for job in jobs}:
        ensure_demos(task, preset, out)
    bar = tqdm(total=len(jobs) + len(rows), initial=len(rows), desc=f"run {preset_name}", unit="run", disable=not progress)
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for row in pool.map(_worker, jobs):
                rows.append(row)
                bar.update(1)
    else:
        for job in jobs:
            rows.append(run_one(*job))
            bar.update(1)
    bar.close()
    manifest = {"preset": asdict(preset), "commit": git_commit(), "hardware": {"machine": platform.machine(), "processor": platform.processor(), "cpus": os.cpu_count()}}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return sorted(rows, key=lambda r: (r["task"], r["method"], r["seed"]))
