"""Where a sweep's runs execute: one after another in the runner, on local worker processes, or
on a Ray cluster; and how workers stop when the runner is stopped."""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from ..errors import Terminated, UsageError
from .methods import get_method
from .run import PendingRun
from .schedule import Dispatcher, encoding_key

EXECUTORS = ("local", "ray")

WORKER_CLEAN_UP_S = 30.0  # how long a stopped runner waits for its workers to clean up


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


def execute(pending: list[PendingRun], executor: str, workers: int, address: str | None, gpus_per_job: float):
    """Run the jobs, yielding rows as they finish."""
    if executor == "ray":
        yield from execute_on_ray(pending, workers, address, gpus_per_job)
    elif workers > 1 and len(pending) > 1:
        pool = ProcessPoolExecutor(max_workers=workers, initializer=_init_worker, initargs=(os.getpid(),))
        dispatcher = Dispatcher(pending, lambda run: encoding_key(get_method(run.job.method), run.job.task))
        running: dict = {}
        try:
            while dispatcher or running:
                while dispatcher and len(running) < workers:
                    run = dispatcher.next()
                    running[pool.submit(_worker, run)] = run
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
        for run in pending:
            yield run.run()


def execute_on_ray(pending, workers: int, address: str | None, gpus_per_job: float):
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
        from ..cpu import pinned_environment

        # A cluster started elsewhere has its own environment: the kernels' pin goes with the runs.
        ray.init(
            address=address,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": pinned_environment()},
        )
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
