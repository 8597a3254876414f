"""The runner: tasks x methods x seeds -> demos, encodings, training, rollouts, result rows.

Every stage is cached: demos per task (atomic HDF5), slot and flat encodings (content-keyed
cache), and one JSON row per run, written atomically when the run finishes. A runner killed at
any point and started again with the same arguments skips the finished rows and redoes only the
unfinished run, so nothing is lost or counted twice.
"""

from __future__ import annotations

import errno
import fcntl
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from ..errors import UsageError
from ..io import remove_stale_staging_under
from ..task.spec import load_task
from ..what import build_encoder
from .executors import EXECUTORS, execute
from .methods import get_method
from .presets import Job, Preset, jobs_of
from .rows import ResultRow, config_hash, finished_row, git_commit, preset_key, row_path, write_manifest
from .run import PendingRun, check_reused_demos, ensure_demos
from .schedule import run_order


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
    out = Path(out)
    hashes = job_hashes(preset)
    if report_only:
        return _finished_rows_only(out, hashes, weights_dir)
    with hold_run_folder(out):
        # What a worker killed in a write left (a lost node, the out-of-memory killer): nothing
        # else writes here while the folder is held, so a staging file of a dead process is litter.
        remove_stale_staging_under(out)
        rows, to_do = _read_back(out, hashes, weights_dir)
        pending = [PendingRun(preset, job, out, weights_dir, rerun_episodes) for job in to_do]
        check_reused_demos(to_do, preset, out)  # before anything is written
        workers = _workers_for(len(pending), workers)
        invocation = _invocation(executor, workers, len(pending), len(rows), preset_key(preset))
        if pending:  # on record from its start: a sweep stopped halfway stays listed
            write_manifest(out / "manifest.json", preset, hashes, rows, invocation)
        # The invocation's wall time counts from here, demo collection included.
        start = time.perf_counter()
        # Demos first, once per task, so parallel workers never collect the same file twice.
        for task in tqdm(
            sorted({job.task for job in to_do}), desc="stage 1/2: demos", unit="task", disable=not progress
        ):
            ensure_demos(task, preset, out)
        invocation.update(demos_s=round(time.perf_counter() - start, 1))
        bar = tqdm(
            total=len(hashes),
            initial=len(rows),
            desc="stage 2/2: encode, train, evaluate",
            unit="run",
            disable=not progress,
        )
        pending = run_order(pending, lambda run: run.job, get_method, list(preset.seeds))
        for ran, row in enumerate(execute(pending, executor, workers, address, preset.gpus_per_job), 1):
            rows.append(row)
            bar.set_postfix_str(f"{row['task']} {row['method']} seed {row['seed']}: {row['status']}")
            bar.update(1)
            # On record as it goes: a sweep stopped later keeps the wall time of what it finished.
            invocation.update(sweep_s=round(time.perf_counter() - start, 1), ran=ran)
            write_manifest(out / "manifest.json", preset, hashes, rows, invocation)
        bar.close()
        remove_stale_staging_under(out)
        invocation.update(
            finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            sweep_s=round(time.perf_counter() - start, 1),
            ran=len(pending),
        )
        write_manifest(out / "manifest.json", preset, hashes, rows, invocation)
    return _in_order(rows)


def _read_back(out: Path, hashes: dict, weights_dir) -> tuple[list[dict], list[Job]]:
    """The finished rows in the run folder, and the jobs that have none."""
    rows, to_do = [], []
    for job, digest in hashes.items():
        row = finished_row(row_path(out, job), digest, get_method(job.method), weights_dir)
        if row is not None:
            rows.append(row)
        else:
            to_do.append(job)
    return rows, to_do


def _finished_rows_only(out: Path, hashes: dict, weights_dir) -> list[dict]:
    rows, to_do = _read_back(out, hashes, weights_dir)
    if not rows:
        raise UsageError(f"{out} holds no finished rows of this sweep: run it first (without --report-only)")
    if to_do:
        print(
            f"pocr-bench: {len(to_do)} of {len(hashes)} runs are not finished; the tables show the rest",
            file=sys.stderr,
        )
    return _in_order(rows)


def _workers_for(runs: int, workers: int) -> int:
    if runs and workers > runs:  # a worker more than there are runs would only idle
        print(f"pocr-bench: {workers} workers for {runs} run(s) to do: starting {runs}", file=sys.stderr)
        return runs
    return workers


def job_hashes(preset: Preset) -> dict[Job, str]:
    """Every job of the preset and its run's hash. It reads every task's definition: once per
    sweep, for the rows and the manifest."""
    return {job: config_hash(preset.config, job) for job in jobs_of(preset)}


def _invocation(executor: str, workers: int, to_run: int, read_back: int, key: str) -> dict:
    """This invocation's entry in the manifest, as it starts."""
    started = time.time()
    return {
        "id": f"{started:.6f}-{os.getpid()}",
        "preset_key": key,  # which of the sweeps sharing the folder it ran
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "finished": None,  # stays None for an invocation that was stopped
        "demos_s": None,  # the wall time of its demo collection
        "sweep_s": None,  # its wall time so far, demos included: a stopped one's, up to its last finished run
        "to_run": to_run,
        "ran": None,  # how many of its runs have finished
        "read_back": read_back,
        "executor": executor,
        "workers": workers,
        "commit": git_commit(),
    }


def _in_order(rows: list[ResultRow]) -> list[dict]:
    return sorted(rows, key=lambda r: (r["task"], r["method"], r["seed"], r.get("demos", 0)))


def _check_sweep(preset: Preset, executor: str) -> None:
    """What a sweep can be refused for before it touches its folder."""
    if executor not in EXECUTORS:
        raise UsageError(f"unknown executor {executor!r}: choose one of {', '.join(EXECUTORS)}")
    if preset.config.compute.device == "cuda" and executor == "local":
        import torch  # noqa: PLC0415 (start-up: bad values are refused without torch)

        if not torch.cuda.is_available():
            raise UsageError(
                "compute.device = cuda, but torch sees no CUDA device here: "
                "add --set compute.device=cpu (or run where a GPU is)"
            )
    if executor == "local":
        _check_numerics(preset.config)
    for task in preset.tasks:
        load_task(task)
    for name in preset.methods:
        get_method(name)


def _check_numerics(config) -> None:
    """A precision that cannot run as documented, refused before any work: bf16 is measured on the
    embedded encoder here, as every encoder built with it is measured again."""
    from ..what.encoder import check_precision  # noqa: PLC0415 (start-up: as above)

    check_precision(config.what.precision)
    if config.what.precision == "bf16":
        build_encoder("effnet", device=config.compute.device, numerics=config.what.numerics())


@contextmanager
def hold_run_folder(out: Path):
    """An exclusive lock on ``out/.lock`` (with the holder's pid in it) for as long as a run
    works in the folder; the kernel releases it when the holder dies, however it dies. A POSIX
    record lock, which forked workers do not inherit: a killed runner's workers, dying a moment
    after it, never hold the folder against the run that resumes it."""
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
