"""Where a sweep's runs execute: one after another in the runner, on local worker processes, or
on a Ray cluster; and how workers stop when the runner is stopped."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from multiprocessing import connection

from ..children import die_with_parent
from ..cpu import pinned_environment
from ..errors import RunsLost, Terminated, UsageError
from .loopback import inside
from .methods import get_method
from .run import PendingRun
from .schedule import Dispatcher, encoding_key

EXECUTORS = ("local", "ray")

WORKER_CLEAN_UP_S = 30.0  # how long a stopped runner waits for its workers to clean up
STOPPING_SIGNALS = {signal.SIGINT, signal.SIGTERM}


_IN_A_RUN = False  # in a local worker: whether SIGTERM finds it in a run, with files to clean up


def _worker(pending: PendingRun) -> dict:
    global _IN_A_RUN
    _IN_A_RUN = True
    try:
        return pending.run()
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
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop_worker)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOPPING_SIGNALS)  # blocked while the runner forked it
    die_with_parent()
    if os.getppid() != parent:  # the runner died before the signal was armed
        os._exit(1)


def execute(pending: list[PendingRun], executor: str, workers: int, address: str | None, gpus_per_job: float):
    """Run the jobs, yielding rows as they finish."""
    if executor == "ray":
        yield from execute_on_ray(pending, workers, address, gpus_per_job)
    elif workers > 1 and len(pending) > 1:
        yield from execute_on_processes(pending, workers)
    else:
        for run in pending:
            yield run.run()


class RemoteTraceback(Exception):
    """The traceback of an error raised in a worker, as the cause of the error the runner raises."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


def _child(run: PendingRun, parent: int, results) -> None:
    """A worker process's one run: its row, or the error it raised, goes back through ``results``."""
    _init_worker(parent)
    try:
        message = ("row", _worker(run))
    except Exception as error:
        message = ("raised", error, traceback.format_exc())
    try:
        results.send(message)
    except Exception:
        if message[0] != "raised":
            raise
        results.send(("raised", RuntimeError(message[2]), message[2]))  # an error that does not pickle
    results.close()


def _lost_worker(run: PendingRun, exitcode: int | None) -> str:
    """Why a worker ended without a row or an error, in words."""
    where = f"{run.job.task} {run.job.method} seed {run.job.seed}"
    if exitcode is not None and exitcode < 0:
        name = signal.Signals(-exitcode).name
        why = f"was killed by {name}"
        if -exitcode == signal.SIGKILL:
            why += ", most likely by the kernel for want of memory (`dmesg` says)"
    else:
        why = f"exited with status {exitcode} before it finished"
    return f"the worker of {where} {why}"


def execute_on_processes(pending: list[PendingRun], workers: int):
    """The runs on up to ``workers`` processes at a time, one process per run, so that a worker
    that dies (the kernel's out-of-memory killer sends SIGKILL) takes only its own run with it:
    the others go on, and the sweep then stops with one line naming the runs lost, which a
    restart redoes."""
    context = multiprocessing.get_context("fork")
    dispatcher = Dispatcher(pending, lambda run: encoding_key(get_method(run.job.method), run.job.task))
    # A worker's end of the pipe it answers on -> (the worker, its run). The worker's exit closes
    # the pipe, so waiting on the pipes alone sees every answer and every death, and a row larger
    # than a pipe's buffer is read while its worker waits to send it.
    running: dict = {}
    lost: list[str] = []
    try:
        while dispatcher or running:
            while dispatcher and len(running) < workers:
                run = dispatcher.next()
                receiving, sending = context.Pipe(duplex=False)
                process = context.Process(target=_child, args=(run, os.getpid(), sending))
                # A stop that arrives while the worker forks waits until it is on the list of
                # those to stop (the worker unblocks the signals once its own handlers are set).
                signal.pthread_sigmask(signal.SIG_BLOCK, STOPPING_SIGNALS)
                try:
                    process.start()
                    running[receiving] = (process, run)
                finally:
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOPPING_SIGNALS)
                sending.close()  # the worker's copy is then the only one: its exit is the pipe's end
            for pipe in connection.wait(list(running)):
                process, run = running.pop(pipe)
                try:
                    message = pipe.recv()
                except EOFError:  # it died before it could answer
                    message = None
                pipe.close()
                process.join()
                dispatcher.finished(run)
                if message is None:
                    lost.append(_lost_worker(run, process.exitcode))
                    print(f"pocr-bench: warning: {lost[-1]}; the other runs go on", file=sys.stderr)
                elif message[0] == "row":
                    yield message[1]
                else:
                    raise message[1] from RemoteTraceback(message[2])
    except BaseException:
        # Interrupted (Ctrl-C, SIGTERM) or a run failed: stop the other runs now rather than
        # wait for them; their rows are not written, so a restart redoes them. Each unwinds its
        # run and removes what it was writing; the runner waits for that (a while at most),
        # since its own exit kills them (their parent-death signal).
        processes = [process for process, _ in running.values()]
        for process in processes:
            process.terminate()
        deadline = time.monotonic() + WORKER_CLEAN_UP_S
        for process in processes:
            process.join(max(0.0, deadline - time.monotonic()))
        raise
    if lost:
        raise RunsLost(
            f"{len(lost)} run(s) lost with their workers ({'; '.join(lost)}): run the sweep again "
            "to redo them (it reads back every finished row), with fewer --workers if memory ran out"
        )


def execute_on_ray(pending, workers: int, address: str | None, gpus_per_job: float):
    try:
        import ray  # noqa: PLC0415 (optional: only --executor ray needs Ray)
    except ImportError:
        raise UsageError("--executor ray needs Ray: pip install 'pocr-bench[ray]'") from None

    # Ray puts its own SIGTERM handler in place (a stack dump, then SIGABRT); the runner's own
    # goes back, so SIGTERM stops a Ray sweep with the one line and exit status 143 of local workers.
    handler = signal.getsignal(signal.SIGTERM)
    if address:
        # A cluster started elsewhere has its own environment: the kernels' pin goes with the runs.
        ray.init(
            address=address,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": pinned_environment()},
        )
    else:
        if not inside():  # Ray's servers would listen on every interface (bench/loopback.py)
            raise UsageError(
                "a private Ray cluster starts only inside the runner's loopback-only namespace: "
                "start the sweep with `pocr-bench run --executor ray`, or pass the address of a Ray cluster you run"
            )
        # address="local": a cluster of its own, never one that a `ray start` on this machine left
        # on record (Ray would join that one otherwise).
        ray.init(
            address="local",
            num_cpus=workers,
            include_dashboard=False,
            log_to_driver=False,
            _node_ip_address="127.0.0.1",
        )
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)
    try:
        import torch  # noqa: PLC0415 (start-up: `--executor` imports this module)

        gpus = gpus_per_job if (address or torch.cuda.is_available()) else 0
        remote = ray.remote(num_cpus=1, num_gpus=gpus)(_worker)
        waiting = [remote.remote(run) for run in pending]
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
