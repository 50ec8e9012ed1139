"""Where episodes run: in this process, in forked worker processes that die with it, or on a Ray cluster.

SIGTERM is turned into an interrupt by :func:`baselines.signals.sigterm_as_interrupt`, so ``kill
PID`` stops an evaluation as Ctrl-C does. On an interrupt or an error the pool's queued jobs are cancelled and its workers terminated. Workers
ignore SIGINT (the parent stops them) and die with the parent even when it is killed outright:
``prctl(PR_SET_PDEATHSIG, SIGKILL)`` on Linux, elsewhere a thread that watches the parent's pid.

:func:`run_jobs_ray` runs the same jobs as Ray tasks (a local Ray by default, or the cluster of
``RAY_ADDRESS``); results come back in job order, so a job list gives the same results either way.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

Job = TypeVar("Job")
Result = TypeVar("Result")

#: ``PR_SET_PDEATHSIG`` of ``<linux/prctl.h>``.
_PR_SET_PDEATHSIG = 1
#: Seconds a terminated worker is given to exit before it is killed.
_TERMINATE_GRACE_S = 2.0
#: The runners by name (``baselines.evaluate --backend``).
BACKENDS = ("processes", "ray")
#: How to install Ray for :func:`run_jobs_ray` (in a venv of its own: ray[rllib] pins gymnasium).
RAY_INSTALL_HINT = 'pip install torch==2.13.0 && pip install -e ".[rllib]" (in a venv of its own)'


def _watch_parent(parent_pid: int, period_s: float = 1.0) -> None:
    while True:
        time.sleep(period_s)
        if os.getppid() != parent_pid:
            os._exit(1)


def die_with_parent(parent_pid: int) -> None:
    """Pool initializer: ignore SIGINT, default SIGTERM, and exit when ``parent_pid`` goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)


def _stop_workers(started_before: set[int]) -> None:
    """Terminate (then kill) the child processes started since ``started_before`` was taken."""
    workers = [p for p in multiprocessing.active_children() if p.pid not in started_before]
    for process in workers:
        process.terminate()
    deadline = time.monotonic() + _TERMINATE_GRACE_S
    for process in workers:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join()


def run_jobs(
    function: Callable[[Job], Result],
    jobs: Sequence[Job],
    workers: int,
    on_result: Callable[[Result], None] | None = None,
) -> list[Result]:
    """``[function(job) for job in jobs]``, in ``min(workers, len(jobs))`` processes.

    One worker (or one job) runs in this process. More run in a pool of forked processes (spawned
    where fork is not available), results in job order; ``on_result`` is called with each as it
    comes. An interrupt or an error cancels what is queued and stops every worker before it
    propagates.
    """
    workers = max(1, min(workers, len(jobs)))
    results: list[Result] = []
    if workers == 1:
        for job in jobs:
            results.append(function(job))
            if on_result is not None:
                on_result(results[-1])
        return results
    context = multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    started_before = {p.pid for p in multiprocessing.active_children()}
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=die_with_parent, initargs=(os.getpid(),)
    )
    try:
        for result in pool.map(function, jobs, chunksize=1):
            results.append(result)
            if on_result is not None:
                on_result(result)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        _stop_workers(started_before)
        raise
    pool.shutdown(wait=True)
    return results


class RayMissingError(ModuleNotFoundError, ValueError):
    """Ray is not installed (a ``ValueError`` too, so command lines print its message)."""


def require_ray() -> None:
    """Raise :class:`RayMissingError` with the install command unless ``ray`` imports."""
    try:
        import ray  # noqa: F401
    except ImportError as err:
        raise RayMissingError(
            f"the ray backend needs Ray, which is not installed ({err}); install it with: {RAY_INSTALL_HINT}",
            name="ray",
        ) from err


def init_local_ray(num_cpus: int) -> None:
    """Start a local Ray of ``num_cpus`` CPUs on the loopback address, without its dashboard."""
    import ray

    ray.init(num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1", logging_level="ERROR")


def run_jobs_ray(
    function: Callable[[Job], Result],
    jobs: Sequence[Job],
    workers: int,
    on_result: Callable[[Result], None] | None = None,
) -> list[Result]:
    """``[function(job) for job in jobs]`` as Ray tasks, at most ``workers`` at a time; results in job order.

    Joins the running Ray of this process, else the cluster of ``RAY_ADDRESS``, else starts a local
    Ray with ``workers`` CPUs on the loopback address (shut down at the end). ``function`` and the jobs travel by pickle, so
    ``function`` must be importable on the workers (a module-level function of an installed
    package). ``on_result`` is called with each result as it arrives. An interrupt or an error
    cancels every task still queued or running before it propagates; a task's exception is raised
    as it was raised on the worker.
    """
    require_ray()
    import ray

    started = False
    if not ray.is_initialized():
        if os.environ.get("RAY_ADDRESS"):
            ray.init(logging_level="ERROR")
        else:
            init_local_ray(max(1, workers))
        started = True
    task = ray.remote(num_cpus=1, max_retries=0)(function)
    results: dict[int, Result] = {}
    pending: dict[Any, int] = {}
    queued = iter(enumerate(jobs))
    try:
        for index, job in queued:
            pending[task.remote(job)] = index
            if len(pending) >= max(1, workers):
                break
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                index = pending.pop(ref)
                try:
                    results[index] = ray.get(ref)
                except ray.exceptions.RayTaskError as err:
                    raise err.as_instanceof_cause() from None
                if on_result is not None:
                    on_result(results[index])
                for next_index, job in queued:
                    pending[task.remote(job)] = next_index
                    break
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
    return [results[index] for index in range(len(jobs))]
