"""One run: its demos (collected once, checked against the run), its method's representation of
them, the training frames, the evaluations during training, and the result row it writes."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from .. import make_env
from ..config import RunConfig
from ..cpu import cpu_kernels
from ..demos.keyframes import check_keyframe_rule, check_task_digest
from ..errors import UsageError
from ..io import package_versions, write_json_atomic
from ..task.spec import generalisation_variant, load_task
from ..viz.curves import TrainingCurves, curves_dir
from .methods import Method, get_method, plugins_of
from .presets import Job, Preset
from .rows import (
    ResultRow,
    checkpoint_digests,
    config_hash,
    git_commit,
    missing_weights,
    row_path,
    task_label,
)

if TYPE_CHECKING:  # torch loads in the functions that need it: `--executor` imports this module
    from ..learn.train import TrainingFrames


@dataclass(frozen=True)
class PendingRun:
    """A job of a sweep that has no finished row yet, with what its run needs (it crosses to a
    worker process or a Ray task whole)."""

    preset: Preset
    job: Job
    out: Path
    weights_dir: str | None = None
    rerun_episodes: int = 0

    def run(self) -> dict:
        return run_one(self.preset, self.job, self.out, self.weights_dir, self.rerun_episodes)


def ensure_demos(task: str, preset: Preset, out: Path) -> Path:
    from ..demos.dataset import collect  # noqa: PLC0415 (start-up: `--executor` imports this module)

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


def keyframe_budget(demos: list) -> int:
    """Rollout steps the longest demo needed: one per keyframe it reached, as discovered (the
    policy imitates the discovered keyframes, not the task file's waypoints)."""
    return max(int(d.is_keyframe.sum()) + 1 for d in demos)


def with_keyframe_budget(task: str, steps: int):
    """The task with its episode limit raised to ``steps`` keyframes where that is more: a rollout
    cut off before the demos' own number of keyframes could not succeed (with the ARM heuristic
    alone, put_rubbish_in_bin's demos reached 8–10 keyframes and the task file allows 7)."""
    spec = load_task(task)
    return replace(spec, max_keyframes=max(spec.max_keyframes, steps))


def check_demo_file(attrs: dict, stored: int, path: Path, preset: Preset, job: Job) -> None:
    """A reused demo file must be the one this configuration collects: same task (as its file
    defines it now), collection seed, image size and keyframe rule, and at least as many demos as
    the run trains on."""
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


def check_reused_demos(jobs: list[Job], preset: Preset, out: Path) -> None:
    """The demo files already in the run folder, against the pending run of each task that needs
    the most demos: a file no run could use is refused before the manifest or a row is written."""
    from ..demos.reader import read_demo_attributes  # noqa: PLC0415 (start-up: `--executor` imports this module)

    for task in sorted({job.task for job in jobs}):
        path = out / "demos" / f"{task_label(task)}.h5"
        if path.is_file():
            attrs, stored = read_demo_attributes(path)
            most = max((job for job in jobs if job.task == task), key=lambda job: job.demos)
            check_demo_file(attrs, stored, path, preset, most)


def run_one(preset: Preset, job: Job, out: Path, weights_dir=None, rerun_episodes: int = 0) -> ResultRow:
    """Train and evaluate one (task, method, seed, demos); returns the result row (also written to
    disk). The final evaluation's first ``rerun_episodes`` rollouts per task are recorded under
    ``out/rerun/<run>/``."""
    config, method = preset.config, get_method(job.method)
    row = _row_header(config, job, method)
    missing = missing_weights(method, weights_dir)
    if missing:
        row |= {"status": "skipped", "reason": f"weights missing: {missing[0]}"}
        write_json_atomic(row_path(out, job), row)
        return row
    row["checkpoints"] = checkpoint_digests(method, weights_dir)
    plugins = plugins_of(method)
    try:
        row |= _train_and_evaluate(preset, job, method, out, weights_dir, rerun_episodes)
    except (Exception, SystemExit) as error:
        if not plugins or isinstance(error, UsageError):
            raise  # a defect of this package is a traceback to fix; bad input, one line
        # A plugin's part that fails is its run's result, so that the sweep's other runs (the
        # built-in ones on the other workers too) go on; the run is tried again next time.
        row |= {
            "status": "failed",
            "reason": f"a plugin's part failed ({', '.join(plugins)}): {_one_line(error)}",
        }
        print(
            f"pocr-bench: warning: {task_label(job.task)} {job.method} seed {job.seed}: {row['reason']}",
            file=sys.stderr,
        )
    write_json_atomic(row_path(out, job), row)
    return row


def _one_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return f"{type(error).__name__}: {lines[0][:300] if lines else ''}".rstrip(": ")


def _train_and_evaluate(
    preset: Preset, job: Job, method: Method, out: Path, weights_dir, rerun_episodes: int
) -> dict:
    """A run's training, its evaluations and its curves: the outcome fields of its row."""
    config = preset.config
    use_threads(config.compute.threads)
    inputs = training_inputs(preset, job, method, out, weights_dir)
    run_name = row_path(out, job).stem
    record_dir = out / "rerun" / run_name if rerun_episodes else None
    budget = keyframe_budget(inputs.demos[: job.demos])
    curves = TrainingCurves(
        curves_dir(out, run_name), f"{job.task} · {job.method} · seed {job.seed} · {job.demos} demos"
    )
    evaluator = Evaluator(config, job, inputs.observer, budget, record_dir, rerun_episodes, curves)
    try:
        _, result = inputs.frames.train(method, config, job.seed, evaluator, on_loss=curves.loss)
    finally:
        evaluator.close()
        curves.close()
    timings = inputs.timings | {"train_eval_s": result.seconds}
    return _result_fields(method, result, evaluator, len(inputs.frames.actions), timings)


def use_threads(threads: int) -> None:
    """Every library's thread count set to a run's: the same however the run was started
    (in-process, on a worker, on Ray, resumed, replayed by ``explain``), since it changes the
    order of floating-point sums and so the results. NumPy's BLAS, scikit-learn's OpenMP and
    OpenCV get it too, so that parallel workers do not each start one thread per core."""
    import torch  # noqa: PLC0415 (start-up: `--executor` imports this module)

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    threadpool_limits(threads)


def _row_header(config: RunConfig, job: Job, method: Method) -> ResultRow:
    """What identifies a row and what produced it."""
    import torch  # noqa: PLC0415 (start-up: `--executor` imports this module)

    return {
        "task": job.task,
        "method": method.name,
        "seed": job.seed,
        "demos": job.demos,
        "config": config.to_dict(),
        "config_hash": config_hash(config, job),
        "versions": package_versions()
        | {"torch": torch.__version__, "cpu kernels": cpu_kernels()}
        | _plugin_versions(method),
        "commit": git_commit(),
    }


def _plugin_versions(method: Method) -> dict[str, str]:
    return dict(label.rsplit(" ", 1) for label in plugins_of(method))


@dataclass
class RunInputs:
    """What a run trains and evaluates from: its training frames, the observer that gives a
    rollout's policy the same inputs, the demos, and what reading and encoding them took."""

    frames: "TrainingFrames"
    observer: object  # a pocr_bench.learn.evaluate.Observer
    demos: list
    timings: dict


def training_inputs(preset: Preset, job: Job, method: Method, out: Path, weights_dir) -> RunInputs:
    """The run's demos (collected if missing, checked against the run), their representation
    (cached) and the training frames; with the online observer and the stages' timings."""
    # start-up: `--executor` imports this module
    from ..demos.reader import read_demos  # noqa: PLC0415
    from ..learn.train import TrainingFrames  # noqa: PLC0415

    config, timings = preset.config, {}
    start = time.perf_counter()
    data = ensure_demos(job.task, preset, out)
    read = read_demos(data)
    check_demo_file(read.attrs, len(read.demos), data, preset, job)
    timings["demos_s"] = time.perf_counter() - start
    start = time.perf_counter()
    arrays, observer = method.kind.encode_demos(
        method, config, job.task, data, read, out / "cache", weights_dir
    )
    timings["encode_s"] = time.perf_counter() - start
    frames = TrainingFrames.of(method, config, read.demos, arrays, job.demos)
    return RunInputs(frames, observer, read.demos, timings)


class Evaluator:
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
        curves=None,
    ):
        """``curves``: a :class:`~pocr_bench.viz.curves.TrainingCurves` that gets each
        evaluation's success rates."""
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
        # The steps ``train`` evaluates at: every ``every``, and the last.
        self.steps = list(range(every, steps + 1, every)) + ([steps] if steps % every else [])
        self.evaluations = len(self.steps)
        self.evaluated, self.novel_curve, self.final, self.curves = 0, [], {}, curves

    def __call__(self, policy) -> float:
        # start-up: `--executor` imports this module
        from ..learn.evaluate import evaluate, evaluation_seeds  # noqa: PLC0415

        self.evaluated += 1
        last = self.evaluated == self.evaluations
        evaluation = self.config.evaluation
        seeds = evaluation_seeds(evaluation.final_episodes if last else evaluation.episodes)
        recorders = None
        if last and self.record_dir is not None:
            # start-up: `--executor` imports this module
            from ..viz.recorders import rollout_recorders  # noqa: PLC0415

            recorders = rollout_recorders(self.record_dir, self.record_episodes)
        success = 0.0
        for name, envs in self.envs.items():
            result = evaluate(envs, policy, self.observer, seeds, recorders)
            if last:
                self.final[name] = result
            if name == self.task:
                success = result.success_rate
            else:
                self.novel_curve.append(result.success_rate)
            if self.curves is not None:
                self.curves.success(self.steps[self.evaluated - 1], name, result.success_rate)
        return success

    def close(self) -> None:
        for envs in self.envs.values():
            for env in envs:
                env.close()


def _result_fields(method: Method, result, evaluator: Evaluator, frames: int, timings: dict) -> ResultRow:
    """A finished run's outcome: the curve, the final rollouts, losses, timings, recordings, the
    failed rollouts' attribution, and the same on the generalisation variant."""
    main = evaluator.final[evaluator.task]
    fields: ResultRow = {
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
    if method.kind.has_slots:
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
        if method.kind.has_slots:
            fields["novel_attribution"] = novel.attribution_counts()
    return fields
