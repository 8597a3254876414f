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
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import Terminated, UsageError
from . import paper
from .config import (
    ComputeConfig,
    DataConfig,
    EvaluationConfig,
    PolicyConfig,
    RunConfig,
    TrainConfig,
    WhatConfig,
    hashed_dict,
)
from .methods import Method, get_method, plugins_of
from .schedule import Dispatcher, encoding_key, run_order

if TYPE_CHECKING:  # numpy is imported by the functions that need it, so `--help` stays light
    import numpy as np


@dataclass(frozen=True)
class Preset:
    """A sweep: which tasks, methods and seeds, and the one configuration every run shares."""

    tasks: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...]
    config: RunConfig
    # The success-vs-demos ablation: these methods on these tasks with each demo count.
    demo_counts: tuple[int, ...] = ()
    demo_methods: tuple[str, ...] = ()
    demo_tasks: tuple[str, ...] = ()
    gpus_per_job: float = 0.0  # requested from Ray per run

    @property
    def collected_demos(self) -> int:
        return max((self.config.data.demos, *self.demo_counts))


def _config(
    demos,
    steps,
    every,
    episodes,
    final_episodes,
    scratch_image_size=128,
    scratch_width=32,
    device="cpu",
    what=WhatConfig(),
    parallel_episodes=1,
) -> RunConfig:
    return RunConfig(
        data=DataConfig(demos=demos),
        train=TrainConfig(steps=steps),
        policy=PolicyConfig(scratch_image_size=scratch_image_size, scratch_width=scratch_width),
        what=what,
        evaluation=EvaluationConfig(
            every=every, episodes=episodes, final_episodes=final_episodes, parallel_episodes=parallel_episodes
        ),
        compute=ComputeConfig(device=device),
    )


# The encoder settings `benchmarks/encode.py` measured fastest on a CPU: 4 images a pass and
# BatchNorm folded (2.0x the slot encoding; embeddings within 1.4e-5 of the reference).
FAST_CPU_ENCODER = WhatConfig(encoder_batch=4, fold_batchnorm=True)


# The paper's rows that need official checkpoints: listed so that a table shows them as skipped.
PAPER_ROWS = ("pocr/sam-liv", "liv")
PRESETS = {
    "smoke": Preset(
        ("pick_up_cup",),
        ("state", "pocr/gt-effnet", "effnet", "scratch", "vima/gt", "pocr/gt-effnet/rnn", "pocr/sam-liv"),
        (0,),
        _config(4, 120, 60, 2, 2, scratch_image_size=64, scratch_width=8),
    ),
    # Sized for under 10 minutes on 2 CPU cores: a sanity-scale comparison, not the paper's
    # protocol. One task, the one that separates the representations (with the unseen-distractor
    # evaluation); 25 demos, where the `state` ceiling already reaches about 85 %.
    "default": Preset(
        ("pick_up_cup",),
        (
            "state",
            "pocr/gt-effnet",
            "pocr/gt-none",
            "pocr/felzenszwalb-effnet",
            "effnet",
            "scratch",
            "vima/gt",
            *PAPER_ROWS,
        ),
        (0,),
        _config(25, 1500, 1500, 20, 20, scratch_image_size=64, scratch_width=8, what=FAST_CPU_ENCODER),
        demo_counts=(10,),
        demo_methods=("state", "pocr/gt-effnet"),
        demo_tasks=("pick_up_cup",),
    ),
    # The comparison at this machine's scale: the paper's seven tasks (and pick_up_cup's
    # unseen-distractor variant), 100 demos, 3 seeds, 50 final rollouts.
    "study": Preset(
        paper.TASKS,
        (
            "state",
            "pocr/gt-effnet",
            "pocr/felzenszwalb-effnet",
            "pocr/felzenszwalb-effnet/no-screen",
            "pocr/felzenszwalb-none",
            "pocr/felzenszwalb-effnet/centroid",
            "pocr/felzenszwalb-effnet/no-loc",
            "pocr/gt-none",
            "effnet",
            "scratch",
            "vima/gt",
            "pocr/sam-liv",
            "pocr/sam-none",
            "pocr/gt-liv",
            "liv",
            "r3m",
            "imagenet",
        ),
        (0, 1, 2),
        _config(100, 3000, 3000, 50, 50, scratch_image_size=64, scratch_width=8, what=FAST_CPU_ENCODER),
    ),
    "paper": Preset(
        paper.TASKS,
        (
            "state",
            "pocr/sam-liv",
            "pocr/sam-r3m",
            "pocr/sam-imagenet",
            "pocr/sam-scratch",
            "pocr/sam-none",
            "pocr/sam-none/centroid",
            "pocr/sam-liv/centroid",
            "pocr/sam-liv/no-loc",
            "pocr/sam-r3m/no-loc",
            "pocr/sam-imagenet/no-loc",
            "pocr/sam-scratch/no-loc",
            "pocr/sam-liv/no-screen",
            "pocr/gt-liv",
            "liv",
            "r3m",
            "imagenet",
            "scratch",
            "vima/gt",
            "pocr/sam-liv/rnn",
            "liv/rnn",
            "r3m/rnn",
            "imagenet/rnn",
        ),
        (0, 1, 2),
        # On a GPU the encoders take 10 rollouts' slots in one batch, not 10 small ones.
        _config(100, 250_000, 25_000, 100, 100, device="cuda", parallel_episodes=10),
        demo_counts=(10, 25, 50),
        demo_methods=("pocr/sam-liv", "liv", "r3m", "imagenet", "scratch"),
        demo_tasks=("pick_up_cup", "put_rubbish_in_bin"),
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
    demos = preset.config.data.demos
    # Seed by seed: a sweep stopped early has every method on every task with the same seeds.
    jobs = [Job(t, m, s, demos) for s in preset.seeds for t in preset.tasks for m in preset.methods]
    jobs += [
        Job(t, m, s, n)
        for t in preset.demo_tasks
        for m in preset.demo_methods
        for s in preset.seeds
        for n in preset.demo_counts
        if n != demos
    ]
    return jobs


def config_hash(config: RunConfig, job: Job) -> str:
    """What a run's result depends on: the whole configuration tree, the job, the method, the
    task as its files define it (with its generalisation variant) and the keyframe rule. The
    lists of jobs are left out, so adding a method or a seed redoes no finished run."""
    from ..demos.keyframes import KEYFRAME_RULE

    method = get_method(job.method)
    plugins = plugins_of(method)
    text = json.dumps(
        {
            "config": hashed_dict(config),
            "job": asdict(job),
            "method": asdict(method),
            "task": task_definition(job.task),
            "keyframe_rule": KEYFRAME_RULE,
            **({"plugins": plugins} if plugins else {}),  # named only when there are, so built-in hashes stay
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def task_definition(task: str) -> str:
    """The task and its generalisation variant as parsed (inherited fields included), so an edit
    of a task file changes the hash of every run of the task, and a reformatting changes none."""
    from ..task.spec import resolve_task_path, tasks_dir

    files = sorted({*tasks_dir().glob("*.toml"), resolve_task_path(task)})
    key = (task, tuple((str(f), hashlib.sha256(f.read_bytes()).hexdigest()) for f in files))
    if key not in _TASK_DEFINITIONS:  # parsing a task builds its assets: once per process
        _TASK_DEFINITIONS[key] = _parsed_task_definition(task)
    return _TASK_DEFINITIONS[key]


_TASK_DEFINITIONS: dict[tuple, str] = {}


def _parsed_task_definition(task: str) -> str:
    from ..task.spec import generalisation_variant, task_dict

    variant = generalisation_variant(task_label(task))
    specs = [task_dict(name) for name in [task] + ([variant] if variant else [])]
    return json.dumps(specs, sort_keys=True, default=str)


def git_commit() -> str:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                cwd=Path(__file__).parent,
                timeout=10,
            ).stdout.strip()
            or "unknown"
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def task_label(task: str) -> str:
    """The task's name, for file names inside the run folder (``task`` may be a path to a file)."""
    from ..task.spec import load_task

    return task if os.sep not in task and not task.endswith(".toml") else load_task(task).name


def row_path(out: Path, job: Job) -> Path:
    return (
        out
        / "rows"
        / f"{task_label(job.task)}__{job.method.replace('/', '_')}__seed{job.seed}__demos{job.demos}.json"
    )


def checkpoint_digests(method: Method, weights_dir=None) -> dict[str, dict[str, str]]:
    """sha256 of every checkpoint file the method uses (the embedded EfficientNet included)."""
    from ..what import weights

    names = [
        *method.weights(),
        *(["effnet"] if method.representation == "slots" or method.what == "effnet" else []),
    ]  # slots: dense descriptors
    return {name: weights.checkpoint_digests(name, weights_dir) for name in names}


def missing_weights(method: Method, weights_dir=None) -> list[str]:
    from ..what import weights

    missing = []
    for name in method.weights():
        entry = weights.get(name)
        for file in entry.files:
            path = weights.file_path(entry, file, weights_dir)
            if (
                file.required and not path.is_file()
            ):  # an optional side file (LIV's config.yaml) is not needed
                missing.append(f"{path} ({weights.how_to_get(name, path)})")
                break
    return missing


def ensure_demos(task: str, preset: Preset, out: Path) -> Path:
    from ..demos.dataset import collect

    path = out / "demos" / f"{task_label(task)}.h5"
    if not path.is_file():
        data = preset.config.data
        collect(
            task,
            preset.collected_demos,
            seed=data.collection_seed,
            out_dir=path.parent,
            image_size=data.image_size,
            progress=False,
        )
    return path


def _representation(
    method: Method, config: RunConfig, task: str, data: Path, demos: tuple, cache: Path, weights_dir
):
    """Per-frame arrays of every stored frame (cached) and the observer that makes them online;
    ``demos`` is the file, already read."""
    import numpy as np

    from ..learn.evaluate import Observer
    from ..learn.inputs import randomised_headings, state_features
    from ..learn.representations import FlatDataset, SlotConfig, SlotDataset
    from ..task.spec import load_task

    proprio = config.policy.proprio
    if method.representation == "state":
        spec = load_task(task)
        features = state_features(
            np.concatenate([d.object_poses for d in demos[1]]), randomised_headings(spec)
        )
        return {"features": features}, Observer(method, proprio_kind=proprio, state_task=spec)
    if method.representation == "slots":
        where = replace(config.where, segmenter=method.where, screening=method.screening)
        dataset = SlotDataset(
            data,
            SlotConfig(where, method.what, method.location, config.what.numerics(), config.compute.device),
            cache,
            weights_dir,
            demos,
        )
        return dataset.load(), Observer(method, representation=dataset.representation, proprio_kind=proprio)
    if method.what == "scratch":
        return {}, Observer(method, proprio_kind=proprio)
    from ..what import build_encoder

    numerics = config.what.numerics()
    encoder = build_encoder(method.what, weights_dir, config.compute.device, numerics)
    flat = FlatDataset(data, method.what, cache, weights_dir, numerics, config.compute.device)
    return flat.load(), Observer(method, encoder=encoder, proprio_kind=proprio)


@dataclass
class TrainingFrames:
    """A run's training set: the policy inputs, targets and episode structure of the stored
    frames of its first ``demos`` episodes (every frame of the file is encoded once)."""

    inputs: dict
    actions: "np.ndarray"
    episodes: "np.ndarray"
    is_keyframe: "np.ndarray"

    @classmethod
    def of(
        cls, method: Method, config: RunConfig, demos: list, arrays: dict, count: int, first: int = 0
    ) -> "TrainingFrames":
        """Episodes ``first`` .. ``first + count - 1`` of the file (``arrays``: its encoded frames)."""
        import numpy as np

        from ..learn.inputs import keyframes_done, policy_inputs

        episode = np.concatenate([np.full(len(d.rgb), i) for i, d in enumerate(demos)])
        keep = (episode >= first) & (episode < first + count)

        def stored(key: str):
            return np.concatenate([getattr(d, key) for d in demos])[keep]

        arrays = {key: value[keep] for key, value in arrays.items() if key != "episode"}
        is_keyframe = stored("is_keyframe")
        inputs = policy_inputs(
            method,
            arrays,
            stored("rgb"),
            stored("proprio"),
            keyframes_done(episode[keep], is_keyframe),
            config.policy.proprio,
        )
        return cls(inputs, stored("actions"), episode[keep], is_keyframe)

    def train(self, method: Method, config: RunConfig, seed: int, evaluate=None, every: int | None = None):
        """``method``'s policy trained on these frames as ``config`` says, calling
        ``evaluate(policy)`` every ``every`` steps (default: ``config.evaluation.every``);
        returns the policy and its :class:`~pocr_bench.learn.train.TrainResult`."""
        from ..learn.train import train

        return train(
            method.policy,
            self.inputs,
            self.actions,
            config.train,
            seed,
            evaluate,
            every or config.evaluation.every,
            self.episodes,
            self.is_keyframe,
            config.policy,
            method.frozen_dim,
            config.what.pca_dims,
            config.compute.device,
        )


def keyframe_budget(demos: list) -> int:
    """Rollout steps the longest demo needed: one per keyframe it reached, as discovered (the
    policy imitates the discovered keyframes, not the task file's waypoints)."""
    return max(int(d.is_keyframe.sum()) + 1 for d in demos)


def with_keyframe_budget(task: str, steps: int):
    """The task with its episode limit raised to ``steps`` keyframes where that is more: a rollout
    cut off before the demos' own number of keyframes could not succeed (with the ARM heuristic
    alone, put_rubbish_in_bin's demos reached 8–10 keyframes and the task file allows 7)."""
    from ..task.spec import load_task

    spec = load_task(task)
    return replace(spec, max_keyframes=max(spec.max_keyframes, steps))


def check_demo_file(attrs: dict, stored: int, path: Path, preset: Preset, job: Job) -> None:
    """A reused demo file must be the one this configuration collects: same task (as its file
    defines it now), collection seed, image size and keyframe rule, and at least as many demos as
    the run trains on."""
    from ..demos.keyframes import check_keyframe_rule, check_task_digest

    data = preset.config.data
    wanted = {"task": task_label(job.task), "seed": data.collection_seed, "image_size": data.image_size}
    # Read as plain values, so that a refusal says "seed = 5", not "seed = np.int64(5)".
    found = {key: value.item() if hasattr(value := attrs.get(key), "item") else value for key in wanted}
    for key, value in wanted.items():
        if found[key] is None or str(found[key]) != str(value):
            raise UsageError(
                f"{path} holds {key} = {found[key]!r}, but this run needs {value!r}: "
                "delete the file (it is collected again) or use another --out"
            )
    if stored < job.demos:
        raise UsageError(
            f"{path} holds {stored} demos, but this run trains on {job.demos}: "
            "delete the file (it is collected again) or use another --out"
        )
    check_keyframe_rule(attrs, path)
    check_task_digest(attrs, path, job.task)


def _check_reused_demos(jobs: list[Job], preset: Preset, out: Path) -> None:
    """The demo files already in the run folder, against the pending run of each task that needs
    the most demos: a file no run could use is refused before the manifest or a row is written."""
    from ..demos.reader import read_demo_attributes

    for task in sorted({job.task for job in jobs}):
        path = out / "demos" / f"{task_label(task)}.h5"
        if path.is_file():
            attrs, stored = read_demo_attributes(path)
            most = max((job for job in jobs if job.task == task), key=lambda job: job.demos)
            check_demo_file(attrs, stored, path, preset, most)


def run_one(preset: Preset, job: Job, out: Path, weights_dir=None, rerun_episodes: int = 0) -> dict:
    """Train and evaluate one (task, method, seed, demos); returns the result row (also written to
    disk). The final evaluation's first ``rerun_episodes`` rollouts per task are recorded under
    ``out/rerun/<run>/``."""
    import cv2
    import torch
    from threadpoolctl import threadpool_limits

    from ..io import write_json_atomic

    config, method = preset.config, get_method(job.method)
    row = _row_header(config, job, method)
    missing = missing_weights(method, weights_dir)
    if missing:
        row |= {"status": "skipped", "reason": f"weights missing: {missing[0]}"}
        write_json_atomic(row_path(out, job), row)
        return row
    row["checkpoints"] = checkpoint_digests(method, weights_dir)
    # The same thread count however the run was started (in-process, worker, Ray, resumed):
    # it changes the order of floating-point sums, so results depend on it. NumPy's BLAS,
    # scikit-learn's OpenMP and OpenCV get the run's threads too, so that parallel workers do
    # not each start one thread per core.
    torch.set_num_threads(config.compute.threads)
    cv2.setNumThreads(config.compute.threads)
    threadpool_limits(config.compute.threads)
    frames, observer, demos, timings = training_inputs(preset, job, method, out, weights_dir)
    record_dir = out / "rerun" / row_path(out, job).stem if rerun_episodes else None
    evaluator = _Evaluator(
        config, job, observer, keyframe_budget(demos[: job.demos]), record_dir, rerun_episodes
    )
    try:
        _, result = frames.train(method, config, job.seed, evaluator)
    finally:
        evaluator.close()
    timings["train_eval_s"] = result.seconds
    row |= _result_fields(method, result, evaluator, len(frames.actions), timings)
    write_json_atomic(row_path(out, job), row)
    return row


def _row_header(config: RunConfig, job: Job, method: Method) -> dict:
    """What identifies a row and what produced it."""
    import torch

    from ..io import package_versions

    return {
        "task": job.task,
        "method": method.name,
        "seed": job.seed,
        "demos": job.demos,
        "config": config.to_dict(),
        "config_hash": config_hash(config, job),
        "versions": package_versions() | {"torch": torch.__version__} | _plugin_versions(method),
        "commit": git_commit(),
    }


def _plugin_versions(method: Method) -> dict[str, str]:
    return dict(label.rsplit(" ", 1) for label in plugins_of(method))


def training_inputs(preset: Preset, job: Job, method: Method, out: Path, weights_dir):
    """The run's demos (collected if missing, checked against the run), their representation
    (cached) and the training frames; with the online observer and the stages' timings."""
    from ..demos.reader import read_demos

    config, timings = preset.config, {}
    start = time.perf_counter()
    data = ensure_demos(job.task, preset, out)
    read = read_demos(data)
    check_demo_file(read[0], len(read[1]), data, preset, job)
    timings["demos_s"] = time.perf_counter() - start
    start = time.perf_counter()
    arrays, observer = _representation(method, config, job.task, data, read, out / "cache", weights_dir)
    timings["encode_s"] = time.perf_counter() - start
    return TrainingFrames.of(method, config, read[1], arrays, job.demos), observer, read[1], timings


class _Evaluator:
    """The evaluations during training, called by ``train`` with the policy: rollouts on the task
    and on its generalisation variant. The last evaluation has the most rollouts (the tables'
    confidence intervals use them); its failures are attributed in the row and its first
    rollouts recorded."""

    def __init__(
        self,
        config: RunConfig,
        job: Job,
        observer,
        keyframes: int,
        record_dir: Path | None,
        record_episodes: int,
    ):
        from .. import make_env
        from ..task.spec import generalisation_variant

        self.config, self.task, self.observer = config, job.task, observer
        self.record_dir, self.record_episodes = record_dir, record_episodes
        self.variant = generalisation_variant(task_label(job.task))
        evaluation = config.evaluation
        lanes = min(evaluation.parallel_episodes, max(evaluation.episodes, evaluation.final_episodes))
        self.envs = {  # task -> the envs its rollouts step side by side in (no more than it has rollouts)
            name: [
                make_env(with_keyframe_budget(name, keyframes), image_size=config.data.image_size)
                for _ in range(lanes)
            ]
            for name in [job.task] + ([self.variant] if self.variant else [])
        }
        every, steps = config.evaluation.every, config.train.steps
        self.evaluations = len(range(every, steps + 1, every)) + (steps % every != 0)
        self.evaluated, self.novel_curve, self.final = 0, [], {}

    def __call__(self, policy) -> float:
        from ..learn.evaluate import evaluate, evaluation_seeds

        self.evaluated += 1
        last = self.evaluated == self.evaluations
        evaluation = self.config.evaluation
        seeds = evaluation_seeds(evaluation.final_episodes if last else evaluation.episodes)
        record = self.record_dir if last else None
        success = 0.0
        for name, envs in self.envs.items():
            result = evaluate(envs, policy, self.observer, seeds, record, self.record_episodes)
            if last:
                self.final[name] = result
            if name == self.task:
                success = result.success_rate
            else:
                self.novel_curve.append(result.success_rate)
        return success

    def close(self) -> None:
        for envs in self.envs.values():
            for env in envs:
                env.close()


def _result_fields(method: Method, result, evaluator: _Evaluator, frames: int, timings: dict) -> dict:
    """A finished run's outcome: the curve, the final rollouts, losses, timings, recordings, the
    failed rollouts' attribution, and the same on the generalisation variant."""
    import numpy as np

    main = evaluator.final[evaluator.task]
    fields = {
        "status": "done",
        "curve": result.curve,
        "max_success": result.max_success,
        "final_success": result.final_success,
        "final_rollouts": [int(s) for s in main.successes],
        "first_keyframe_error_m": float(np.mean(main.first_keyframe_errors)),
        "final_loss": float(np.mean(result.losses[-20:])),
        "timings": timings,
        "frames": frames,
        "recordings": [path for name in evaluator.envs for path in evaluator.final[name].recordings],
    }
    if method.representation == "slots":
        fields["attribution"] = main.attribution_counts()
    if evaluator.variant:
        novel = evaluator.final[evaluator.variant]
        fields |= {
            "novel_task": evaluator.variant,
            "novel_curve": evaluator.novel_curve,
            "novel_max_success": max(evaluator.novel_curve),
            "novel_final_success": evaluator.novel_curve[-1],
            "novel_final_rollouts": [int(s) for s in novel.successes],
        }
        if method.representation == "slots":
            fields["novel_attribution"] = novel.attribution_counts()
    return fields


WORKER_CLEAN_UP_S = 30.0  # how long a stopped runner waits for its workers to clean up
_IN_A_RUN = False  # in a local worker: whether SIGTERM finds it in a run, with files to clean up


def _worker(args):
    global _IN_A_RUN
    _IN_A_RUN = True
    try:
        return run_one(*args)
    except Terminated:
        # Its staging files were removed on the way here, and the recordings it had started,
        # even one the signal caught before its owner held it, are removed now.
        recording = sys.modules.get("pocr_bench.viz.recording")
        if recording is not None:
            recording.remove_open_staging()
        os._exit(143)
    finally:
        _IN_A_RUN = False


def _stop_worker(signum, frame):
    """SIGTERM in a local worker: in a run, unwind it so that every ``finally`` removes what it
    was writing (a row, a cache, a recording); idle, exit at once and quietly."""
    if _IN_A_RUN:
        raise Terminated()
    os._exit(143)


def _init_worker(parent: int) -> None:
    """Worker initialiser. The runner alone answers Ctrl-C and SIGTERM (it stops the workers and
    says so in one line), so a worker ignores Ctrl-C, and on SIGTERM cleans up and exits quietly
    (:func:`_stop_worker`). And the kernel kills this worker when the runner dies, even by
    SIGKILL, so no orphan keeps computing (or writes a row) for a sweep that is gone."""
    import ctypes
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop_worker)
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG (Linux)
    except (OSError, AttributeError):
        return  # not Linux: the pool's own shutdown is all there is
    if os.getppid() != parent:  # the runner died before the signal was armed
        os._exit(1)


EXECUTORS = ("local", "ray")


def resolve_preset(preset_name: str, tasks=None, methods=None, seeds=None, overrides=()) -> Preset:
    """The named preset, narrowed to ``tasks`` / ``methods`` / ``seeds`` and with ``--set``
    ``overrides`` (``KEY=VALUE``) applied to its configuration."""
    from .config import with_overrides

    if preset_name not in PRESETS:
        raise UsageError(f"unknown preset {preset_name!r}: choose one of {', '.join(PRESETS)}")
    preset = PRESETS[preset_name]
    preset = replace(
        preset,
        tasks=tuple(tasks or preset.tasks),
        methods=tuple(methods or preset.methods),
        seeds=tuple(preset.seeds if seeds is None else seeds),
        config=with_overrides(preset.config, overrides),
    )
    if tasks or methods:  # an explicit selection narrows the demo-count ablation too
        preset = replace(
            preset,
            demo_tasks=tuple(t for t in preset.demo_tasks if t in preset.tasks),
            demo_methods=tuple(m for m in preset.demo_methods if m in preset.methods),
        )
    return preset


def seed_rows(preset: Preset, out: Path, rows_json: Path) -> int:
    """Put the finished rows of a report's ``rows.json`` that this sweep would compute (the same
    job and configuration hash) into ``out/rows``, where the sweep reads them back instead of
    running them; a row already there is kept. Returns how many were put there."""
    from ..io import write_json_atomic

    try:
        rows = json.loads(Path(rows_json).read_text())
        if not isinstance(rows, list):
            raise ValueError("not a list of rows")
    except (OSError, ValueError) as e:
        raise UsageError(f"--rows-from {rows_json}: not a report's rows.json ({e})") from None
    wanted = {
        (j.task, j.method, j.seed, j.demos): (j, config_hash(preset.config, j)) for j in jobs_of(preset)
    }
    for index, row in enumerate(rows):
        problem = row_problem(row)
        if problem:
            raise UsageError(f"--rows-from {rows_json}: row {index} {problem}: pass a report's rows.json")
    seeded = 0
    for row in rows:
        key = (row.get("task"), row.get("method"), row.get("seed"), row.get("demos"))
        if key not in wanted or row.get("status") != "done" or row.get("config_hash") != wanted[key][1]:
            continue
        path = row_path(out, wanted[key][0])
        if not path.exists():
            write_json_atomic(path, row)
            seeded += 1
    return seeded


# What the tables read of a finished row (a row without them is no finished run).
FINISHED_FIELDS = (
    "task",
    "method",
    "seed",
    "demos",
    "config_hash",
    "status",
    "final_success",
    "max_success",
    "final_rollouts",
    "curve",
)


def row_problem(row) -> str | None:
    """What keeps ``row`` from being a result row, or None."""
    if not isinstance(row, dict):
        return "is not a JSON object"
    needed = FINISHED_FIELDS if row.get("status") == "done" else ("status",)  # a skipped one: why it was
    missing = [key for key in needed if key not in row]
    return f"lacks {', '.join(missing)}" if missing else None


def finished_row(path: Path, expected_hash: str, method: Method, weights_dir=None) -> dict | None:
    """The row at ``path`` if it is a finished run of this configuration; None when it must be
    (re)done: missing, damaged (with a warning), of another configuration, or skipped for a
    reason that no longer holds (the weights have appeared)."""
    if not path.is_file():
        return None
    try:
        row = json.loads(path.read_text())
        problem = row_problem(row)
        if problem:
            raise ValueError(f"it {problem}")
    except (OSError, ValueError) as e:
        print(f"pocr-bench: warning: {path} is damaged ({e}); the run is redone", file=sys.stderr)
        return None
    if row.get("config_hash") != expected_hash:
        return None
    if row.get("status") == "skipped" and not missing_weights(method, weights_dir):
        return None
    return row


def run_sweep(
    preset: Preset,
    out: Path,
    workers: int = 1,
    weights_dir=None,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
    rerun_episodes: int = 0,
    report_only: bool = False,
) -> list[dict]:
    """Every job of the preset that has no finished row yet, on local worker processes or a Ray
    cluster; returns all rows, finished before or now. ``report_only``: run nothing, return the
    finished rows (the tables of a sweep still under way, or stopped early). One run at a time
    holds a run folder: a second one is refused, naming the first (a report-only one is not)."""
    _check_sweep(preset, executor)
    if report_only:
        return _sweep(
            preset, Path(out), workers, weights_dir, progress, executor, address, rerun_episodes, True
        )
    with hold_run_folder(Path(out)):
        return _sweep(
            preset, Path(out), workers, weights_dir, progress, executor, address, rerun_episodes, False
        )


def _check_sweep(preset: Preset, executor: str) -> None:
    """What a sweep can be refused for before it touches its folder."""
    from ..task.spec import load_task

    if executor not in EXECUTORS:
        raise UsageError(f"unknown executor {executor!r}: choose one of {', '.join(EXECUTORS)}")
    if preset.config.compute.device == "cuda" and executor == "local":
        import torch

        if not torch.cuda.is_available():
            raise UsageError(
                "compute.device = cuda, but torch sees no CUDA device here: "
                "add --set compute.device=cpu (or run where a GPU is)"
            )
    if executor == "local":
        from ..what.encoder import check_precision

        check_precision(preset.config.what.precision, preset.config.compute.device)
    for task in preset.tasks:
        load_task(task)
    for name in preset.methods:
        get_method(name)


@contextmanager
def hold_run_folder(out: Path):
    """An exclusive lock on ``out/.lock`` (with the holder's pid in it) for as long as a run
    works in the folder; the kernel releases it when the holder dies, however it dies. A POSIX
    record lock, which forked workers do not inherit: a killed runner's workers, dying a moment
    after it, never hold the folder against the run that resumes it."""
    import errno
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".lock", "a+") as lock:
        try:
            fcntl.lockf(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EACCES, errno.EAGAIN):
                raise
            lock.seek(0)
            holder = lock.read().strip() or "unknown"
            raise UsageError(
                f"another run (pid {holder}) is working in {out}: wait for it to finish, or use another --out"
            ) from None
        lock.seek(0)
        lock.truncate()
        lock.write(str(os.getpid()))
        lock.flush()
        try:
            yield
        finally:
            fcntl.lockf(lock, fcntl.LOCK_UN)


def _sweep(
    preset: Preset,
    out: Path,
    workers: int,
    weights_dir,
    progress: bool,
    executor: str,
    address: str | None,
    rerun_episodes: int,
    report_only: bool,
) -> list[dict]:
    """:func:`run_sweep`'s work, once its folder is held (or only read)."""
    from tqdm import tqdm

    out = Path(out)
    pending, rows = [], []
    # Hashing reads every task's definition: once per sweep, for the rows and the manifest.
    hashes = {job: config_hash(preset.config, job) for job in jobs_of(preset)}
    for job, digest in hashes.items():
        row = finished_row(row_path(out, job), digest, get_method(job.method), weights_dir)
        if row is not None:
            rows.append(row)
        else:
            pending.append((preset, job, out, weights_dir, rerun_episodes))
    if report_only:
        if not rows:
            raise UsageError(
                f"{out} holds no finished rows of this sweep: run it first (without --report-only)"
            )
        if pending:
            print(
                f"pocr-bench: {len(pending)} of {len(pending) + len(rows)} runs are not finished; "
                "the tables show the rest",
                file=sys.stderr,
            )
        pending = []
    _check_reused_demos([args[1] for args in pending], preset, out)  # before anything is written
    if pending and workers > len(pending):  # a worker more than there are runs would only idle
        print(
            f"pocr-bench: {workers} workers for {len(pending)} run(s) to do: starting {len(pending)}",
            file=sys.stderr,
        )
        workers = len(pending)
    started = time.time()
    invocation = {
        "id": f"{started:.6f}-{os.getpid()}",
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "finished": None,  # stays None for an invocation that was stopped
        "sweep_s": None,
        "to_run": len(pending),
        "ran": None,  # known when it finishes; a stopped one's finished rows are in rows/
        "read_back": len(rows),
        "executor": executor,
        "workers": workers,
        "commit": git_commit(),
    }
    if pending:  # on record from its start: a sweep stopped halfway stays listed
        _write_manifest(out / "manifest.json", preset, hashes, rows, invocation)
    # Demos first, once per task, so parallel workers never collect the same file twice.
    for task in tqdm(
        sorted({args[1].task for args in pending}), desc="stage 1/2: demos", unit="task", disable=not progress
    ):
        ensure_demos(task, preset, out)
    start = time.perf_counter()
    bar = tqdm(
        total=len(pending) + len(rows),
        initial=len(rows),
        desc="stage 2/2: encode, train, evaluate",
        unit="run",
        disable=not progress,
    )
    pending = run_order(pending, lambda args: args[1], get_method, list(preset.seeds))
    for row in _execute(pending, executor, workers, address, preset.gpus_per_job):
        rows.append(row)
        bar.set_postfix_str(f"{row['task']} {row['method']} seed {row['seed']}: {row['status']}")
        bar.update(1)
    bar.close()
    invocation.update(
        finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        sweep_s=round(time.perf_counter() - start, 1),
        ran=len(pending),
    )
    _write_manifest(out / "manifest.json", preset, hashes, rows, invocation)
    return sorted(rows, key=lambda r: (r["task"], r["method"], r["seed"], r.get("demos", 0)))


def _write_manifest(path: Path, preset: Preset, hashes: dict, rows: list[dict], invocation: dict) -> None:
    """The sweep's manifest: its configuration, every job's hash, the finished rows' stages and
    checkpoints, and every invocation so far, this one (by its id) in its latest state."""
    from ..io import package_versions, write_json_atomic

    stages: dict[str, float] = {}
    for row in rows:
        for stage, seconds in (row.get("timings") or {}).items():
            stages[stage] = round(stages.get(stage, 0.0) + seconds, 1)
    history = [i for i in _manifest_history(path) if i.get("id") != invocation["id"]]
    manifest = {
        "preset": asdict(preset),
        "config": preset.config.to_dict(),
        "config_digest": preset.config.digest(),
        "config_hashes": {row_path(path.parent, job).stem: digest for job, digest in hashes.items()},
        "versions": package_versions(),
        "runs": len(rows),
        "stage_s_summed_over_runs": stages,
        "checkpoints": {
            name: files for row in rows for name, files in (row.get("checkpoints") or {}).items()
        },
        "hardware": {
            "machine": platform.machine(),
            "processor": platform.processor(),
            "cpus": os.cpu_count(),
        },
        "invocations": history + [invocation],
    }
    write_json_atomic(path, manifest)


def segmenters_used(rows: list[dict]) -> list[tuple[str, str]]:
    """(task, segmenter) of every finished slot run whose masks are not the simulator's."""
    pairs = {
        (task_label(r["task"]), get_method(r["method"]).where)
        for r in rows
        if r.get("status") == "done" and get_method(r["method"]).representation == "slots"
    }
    return sorted(p for p in pairs if p[1] != "gt")


def _manifest_history(path: Path) -> list[dict]:
    """The invocations a previous manifest recorded; a damaged one is set aside (with a warning)
    and the history starts again."""
    if not path.is_file():
        return []
    try:
        history = json.loads(path.read_text()).get("invocations", [])
        if not isinstance(history, list):
            raise ValueError("its invocations are not a list")
        return history
    except (OSError, ValueError, AttributeError) as e:
        aside = path.with_name(f"{path.name}.damaged-{int(time.time())}")
        os.replace(path, aside)
        print(
            f"pocr-bench: warning: {path} was damaged ({e}); set aside as {aside.name} and rebuilt",
            file=sys.stderr,
        )
        return []


def _execute(pending: list[tuple], executor: str, workers: int, address: str | None, gpus_per_job: float):
    """Run the jobs, yielding rows as they finish."""
    if executor == "ray":
        yield from _execute_on_ray(pending, workers, address, gpus_per_job)
    elif workers > 1 and len(pending) > 1:
        pool = ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(os.getpid(),))
        dispatcher = Dispatcher(pending, lambda args: encoding_key(get_method(args[1].method), args[1].task))
        running: dict = {}
        try:
            while dispatcher or running:
                while dispatcher and len(running) < workers:
                    args = dispatcher.next()
                    running[pool.submit(_worker, args)] = args
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    dispatcher.finished(running.pop(future))
                    yield future.result()
        except BaseException:
            # Interrupted (Ctrl-C, SIGTERM) or a run failed: stop the other runs now rather than
            # wait for them; their rows are not written, so a restart redoes them.
            workers = list(getattr(pool, "_processes", {}).values())
            for process in workers:
                process.terminate()
            # Each unwinds its run and removes what it was writing; the runner waits for that
            # (a while at most), since its own exit kills them (their parent-death signal).
            deadline = time.monotonic() + WORKER_CLEAN_UP_S
            for process in workers:
                process.join(max(0.0, deadline - time.monotonic()))
            raise
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
    else:
        for args in pending:
            yield run_one(*args)


def _execute_on_ray(pending, workers: int, address: str | None, gpus_per_job: float):
    try:
        import ray
    except ImportError:
        raise UsageError("--executor ray needs Ray: pip install 'pocr-bench[ray]'") from None
    import signal
    import threading

    # Ray puts its own SIGTERM handler in place (a stack dump, then SIGABRT); the runner's own
    # goes back, so SIGTERM stops a Ray sweep with the one line and exit status 143 of local workers.
    handler = signal.getsignal(signal.SIGTERM)
    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    else:
        from .loopback import inside

        if not inside():  # Ray's servers would listen on every interface (bench/loopback.py)
            raise UsageError(
                "a private Ray cluster starts only inside the runner's loopback-only namespace: "
                "start the sweep with `pocr-bench run --executor ray`, or pass the address of a Ray cluster you run"
            )
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, _node_ip_address="127.0.0.1")
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)
    try:
        import torch

        gpus = gpus_per_job if (address or torch.cuda.is_available()) else 0
        remote = ray.remote(num_cpus=1, num_gpus=gpus)(_worker)
        waiting = [remote.remote(args) for args in pending]
        while waiting:
            # A second at a time: a signal's handler runs only between the waits (ray.wait blocks
            # in Ray's own code), so SIGTERM and Ctrl-C stop the sweep at once.
            try:
                done, waiting = ray.wait(waiting, num_returns=1, timeout=1.0)
            except SystemError as e:
                # Ray runs the handler inside its own call and wraps what it raised (the runner's
                # SIGTERM, a Ctrl-C): that, not the wrapper, is what stops the sweep.
                if isinstance(e.__cause__, (KeyboardInterrupt, Terminated)):
                    raise e.__cause__ from None
                raise
            if done:
                yield ray.get(done[0])
    finally:
        ray.shutdown()
