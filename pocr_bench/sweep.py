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
from concurrent.futures import ProcessPoolExecutor, as_completed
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
    image_size: int = 128          # camera image side
    scratch_image_size: int = 128  # input side of the CNNs trained from scratch
    scratch_width: int = 32        # their first layer's channels
    # The success-vs-demos ablation: these methods on these tasks with each demo count.
    demo_counts: tuple[int, ...] = ()
    demo_methods: tuple[str, ...] = ()
    demo_tasks: tuple[str, ...] = ()
    gpus_per_job: float = 0.0      # requested from Ray per run

    @property
    def collected_demos(self) -> int:
        return max((self.demos, *self.demo_counts))


PRESETS = {
    "smoke": Preset(("pick_up_cup",), ("pocr/gt-effnet", "effnet", "scratch", "vima/gt", "pocr/gt-effnet/rnn", "pocr/sam-liv"), (0,),
                    demos=4, steps=120, eval_every=60, eval_episodes=2, scratch_image_size=64, scratch_width=8),
    # Sized for about 10 minutes on 2 CPU cores: a sanity-scale comparison, not the paper's protocol.
    "default": Preset(
        ("pick_up_cup", "close_box"),
        ("pocr/gt-effnet", "pocr/gt-none", "pocr/felzenszwalb-effnet", "effnet", "scratch", "vima/gt", "pocr/sam-liv", "liv"),
        (0,), demos=20, steps=1500, eval_every=750, eval_episodes=10, scratch_image_size=64, scratch_width=8,
        demo_counts=(10,), demo_methods=("pocr/gt-effnet", "effnet"), demo_tasks=("pick_up_cup",),
    ),
    "paper": Preset(
        ("pick_up_cup", "put_rubbish_in_bin", "stack_wine", "phone_on_base", "water_plants", "close_box", "close_laptop_lid"),
        ("pocr/sam-liv", "pocr/sam-r3m", "pocr/sam-imagenet", "pocr/sam-scratch", "pocr/sam-none", "pocr/sam-none/centroid",
         "pocr/sam-liv/centroid", "pocr/sam-liv/no-loc", "pocr/sam-r3m/no-loc", "pocr/sam-imagenet/no-loc", "pocr/sam-scratch/no-loc",
         "pocr/sam-liv/no-screen", "pocr/gt-liv", "liv", "r3m", "imagenet", "scratch", "vima/gt",
         "pocr/sam-liv/rnn", "liv/rnn", "r3m/rnn", "imagenet/rnn"),
        (0, 1, 2), demos=100, steps=250_000, eval_every=25_000, eval_episodes=100,
        demo_counts=(10, 25, 50), demo_methods=("pocr/sam-liv", "liv", "r3m", "imagenet", "scratch"), demo_tasks=("pick_up_cup", "put_rubbish_in_bin"),
        gpus_per_job=0.25,
    ),
}


@dataclass(frozen=True)
class Job:
    task: str
    method: str
    seed: int
    demos: int


def jobs_of(preset: Preset) -> list[Job]:
    jobs = [Job(t, m, s, preset.demos) for t in preset.tasks for m in preset.methods for s in preset.seeds]
    jobs += [Job(t, m, s, n) for t in preset.demo_tasks for m in preset.demo_methods for s in preset.seeds for n in preset.demo_counts if n != preset.demos]
    return jobs


def config_hash(preset: Preset, job: Job) -> str:
    # What a run's result depends on: its job and the preset's sizes. The lists of jobs are left
    # out (adding a method must not redo finished runs), and so is the number of demos collected,
    # as a run trains on the first `job.demos`, the same whatever the file holds.
    sizes = {k: v for k, v in asdict(preset).items() if k not in ("tasks", "methods", "seeds", "demos", "demo_counts", "demo_methods", "demo_tasks", "gpus_per_job")}
    text = json.dumps({"preset": sizes, "job": asdict(job), "method": asdict(get_method(job.method))}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def row_path(out: Path, job: Job) -> Path:
    return out / "rows" / f"{job.task}__{job.method.replace('/', '_')}__seed{job.seed}__demos{job.demos}.json"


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
        collect(task, preset.collected_demos, seed=0, out_dir=path.parent, image_size=preset.image_size, progress=False)
    return path


def _representation(method: Method, data: Path, demos: tuple, cache: Path, weights_dir):
    """Per-frame arrays of every stored frame (cached) and the observer that makes them online;
    ``demos`` is the file, already read."""
    from .evaluate import Observer
    from .slots import FlatDataset, SlotConfig, SlotDataset
    from .where.pipeline import WhereConfig

    if method.representation == "slots":
        config = SlotConfig(WhereConfig(method.where, screening=method.screening), method.what, method.location)
        dataset = SlotDataset(data, config, cache, weights_dir, demos)
        return dataset.load(), Observer(method, representation=dataset.representation)
    if method.what == "scratch":
        return {}, Observer(method)
    from .what import build_encoder

    return FlatDataset(data, method.what, cache, weights_dir).load(), Observer(method, encoder=build_encoder(method.what, weights_dir))


def run_one(preset: Preset, job: Job, out: Path, weights_dir=None, rerun_episodes: int = 0) -> dict:
    """Train and evaluate one (task, method, seed, demos); returns the result row (also written to
    disk). The final evaluation's first ``rerun_episodes`` rollouts per task are recorded under
    ``out/rerun/<run>/``."""
    import numpy as np
    import torch

    from . import make_env
    from .demos.dataset import package_versions, write_json_atomic
    from .evaluate import evaluate, evaluation_seeds
    from .inputs import keyframes_done, policy_inputs
    from .segcheck import read_demos
    from .train import TrainConfig, train

    method = get_method(job.method)
    row = {
        "task": job.task, "method": method.name, "seed": job.seed, "demos": job.demos, "preset": asdict(preset),
        "config_hash": config_hash(preset, job), "versions": package_versions() | {"torch": torch.__version__}, "commit": git_commit(),
    }
    missing = missing_weights(method, weights_dir)
    if missing:
        row |= {"status": "skipped", "reason": f"weights missing: {missing[0]}"}
        write_json_atomic(row_path(out, job), row)
        return row
    if os.environ.get("POCR_WORKER"):  # parallel workers share the cores: one thread each
        torch.set_num_threads(1)

    timings = {}
    start = time.perf_counter()
    data = ensure_demos(job.task, preset, out)
    read = read_demos(data)
    demos = read[1]
    timings["demos_s"] = time.perf_counter() - start

    start = time.perf_counter()
    arrays, observer = _representation(method, data, read, out / "cache", weights_dir)
    timings["encode_s"] = time.perf_counter() - start
    # Every stored frame is encoded once per file; a run trains on its first `demos` episodes.
    episode = np.concatenate([np.full(len(d.rgb), i) for i, d in enumerate(demos)])
    keep = episode < job.demos

    def frames(key: str) -> np.ndarray:
        return np.concatenate([getattr(d, key) for d in demos])[keep]

    arrays = {key: value[keep] for key, value in arrays.items() if key != "episode"}
    is_keyframe = frames("is_keyframe")
    inputs = policy_inputs(method, arrays, frames("rgb"), frames("proprio"), keyframes_done(episode[keep], is_keyframe))

    envs = {name: make_env(name, image_size=preset.image_size) for name in [job.task] + ([GENERALISATION[job.task]] if job.task in GENERALISATION else [])}
    seeds = evaluation_seeds(preset.eval_episodes)
    evaluations = len(range(preset.eval_every, preset.steps + 1, preset.eval_every)) + (preset.steps % preset.eval_every != 0)
    evaluated, novel_curve, final = 0, [], {}

    def evaluate_policy(policy):
        # The last evaluation's failures are attributed in the row and its first rollouts recorded.
        nonlocal evaluated
        evaluated += 1
        last = evaluated == evaluations
        record = out / "rerun" / row_path(out, job).stem if last and rerun_episodes else None
        success = 0.0
        for name, env in envs.items():
            result = evaluate(env, policy, observer, seeds, record, rerun_episodes)
            if last:
                final[name] = result
            if name == job.task:
                success = result.success_rate
            else:
                novel_curve.append(result.success_rate)
        return success

    config = TrainConfig(preset.steps, eval_every=preset.eval_every, seed=job.seed, scratch_image_size=preset.scratch_image_size, scratch_width=preset.scratch_width)
    _, result = train(method.policy, inputs, frames("actions"), config, evaluate_policy, episode[keep], is_keyframe)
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
        "frames": int(keep.sum()),
        "recordings": [path for name in envs for path in final[name].recordings],
    }
    if method.representation == "slots":
        row["attribution"] = final[job.task].attribution_counts()
    if job.task in GENERALISATION:
        row |= {"novel_task": GENERALISATION[job.task], "novel_curve": novel_curve, "novel_max_success": max(novel_curve), "novel_final_success": novel_curve[-1]}
        if method.representation == "slots":
            row["novel_attribution"] = final[GENERALISATION[job.task]].attribution_counts()
    write_json_atomic(row_path(out, job), row)
    return row


def _worker(args):
    os.environ["POCR_WORKER"] = "1"
    return run_one(*args)


EXECUTORS = ("local", "ray")


def run_sweep(preset_name: str, tasks=None, methods=None, seeds=None, out=None, workers: int = 1, weights_dir=None, progress: bool = True,
              executor: str = "local", address: str | None = None, rerun_episodes: int = 0) -> list[dict]:
    """Every job of the preset (narrowed by tasks / methods / seeds) that has no finished row yet,
    on local worker processes or a Ray cluster; returns all rows, finished before or now."""
    from tqdm import tqdm

    from .taskspec import load_task

    if preset_name not in PRESETS:
        raise UsageError(f"unknown preset {preset_name!r}: choose one of {', '.join(PRESETS)}")
    if executor not in EXECUTORS:
        raise UsageError(f"unknown executor {executor!r}: choose one of {', '.join(EXECUTORS)}")
    preset = PRESETS[preset_name]
    preset = replace(preset, tasks=tuple(tasks or preset.tasks), methods=tuple(methods or preset.methods), seeds=tuple(preset.seeds if seeds is None else seeds))
    if tasks or methods:  # an explicit selection narrows the demo-count ablation too
        preset = replace(preset, demo_tasks=tuple(t for t in preset.demo_tasks if t in preset.tasks), demo_methods=tuple(m for m in preset.demo_methods if m in preset.methods))
    for task in preset.tasks:
        load_task(task)
    for name in preset.methods:
        get_method(name)
    out = Path(out or f"runs/{preset_name}")
    pending, rows = [], []
    for job in jobs_of(preset):
        path = row_path(out, job)
        if path.is_file():
            row = json.loads(path.read_text())
            if row.get("config_hash") == config_hash(preset, job):
                rows.append(row)
                continue
        pending.append((preset, job, out, weights_dir, rerun_episodes))
    # Demos first, once per task, so parallel workers never collect the same file twice.
    for task in tqdm(sorted({args[1].task for args in pending}), desc="stage 1/2: demos", unit="task", disable=not progress):
        ensure_demos(task, preset, out)
    start, started = time.perf_counter(), time.time()
    bar = tqdm(total=len(pending) + len(rows), initial=len(rows), desc="stage 2/2: encode, train, evaluate", unit="run", disable=not progress)
    for row in _execute(pending, executor, workers, address, preset.gpus_per_job):
        rows.append(row)
        bar.set_postfix_str(f"{row['task']} {row['method']} seed {row['seed']}: {row['status']}")
        bar.update(1)
    bar.close()
    from .demos.dataset import package_versions, write_json_atomic

    stages: dict[str, float] = {}
    for row in rows:
        for stage, seconds in (row.get("timings") or {}).items():
            stages[stage] = round(stages.get(stage, 0.0) + seconds, 1)
    invocation = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)), "sweep_s": round(time.perf_counter() - start, 1),
                  "ran": len(pending), "read_back": len(rows) - len(pending), "executor": executor, "workers": workers, "commit": git_commit()}
    path = out / "manifest.json"
    history = json.loads(path.read_text()).get("invocations", []) if path.is_file() else []
    manifest = {
        "preset": asdict(preset), "config_hashes": {row_path(out, job).stem: config_hash(preset, job) for job in jobs_of(preset)},
        "versions": package_versions(), "runs": len(rows), "stage_s_summed_over_runs": stages,
        "hardware": {"machine": platform.machine(), "processor": platform.processor(), "cpus": os.cpu_count()},
        "invocations": history + [invocation],  # every start of this sweep, the first one did the work
    }
    write_json_atomic(path, manifest)
    return sorted(rows, key=lambda r: (r["task"], r["method"], r["seed"], r.get("demos", 0)))


def _execute(pending: list[tuple], executor: str, workers: int, address: str | None, gpus_per_job: float):
    """Run the jobs, yielding rows as they finish."""
    if executor == "ray":
        yield from _execute_on_ray(pending, workers, address, gpus_per_job)
    elif workers > 1 and len(pending) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for future in as_completed([pool.submit(_worker, args) for args in pending]):
                yield future.result()
    else:
        for args in pending:
            yield run_one(*args)


def _execute_on_ray(pending, workers: int, address: str | None, gpus_per_job: float):
    try:
        import ray
    except ImportError:
        raise UsageError("--executor ray needs Ray: pip install 'pocr-bench[ray]'") from None
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    else:  # a private local cluster, reachable from this machine only
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    try:
        import torch

        gpus = gpus_per_job if (address or torch.cuda.is_available()) else 0
        remote = ray.remote(num_cpus=1, num_gpus=gpus)(_worker)
        waiting = [remote.remote(args) for args in pending]
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            yield ray.get(done[0])
    finally:
        ray.shutdown()
