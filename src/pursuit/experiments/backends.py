"""Experiments layer, where the study's runs execute: a local process pool or Ray tasks. Both run the same
top-level function on the same plain-dict arguments, so they give the same results; only the scheduling differs.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context

Job = tuple[str, tuple]  # (name, args of the function)


class RayUnavailable(RuntimeError):
    """The Ray backend was asked for but Ray is not installed."""


def _single_threaded_env() -> None:
    # each worker runs one run with train.threads torch threads; BLAS pools beyond that only oversubscribe
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def run_local(fn: Callable, jobs: Sequence[Job], workers: int, on_tick: Callable[[dict], None],
              tick_s: float = 5.0) -> dict[str, object]:
    """Run ``fn(*args)`` for every job on a pool of ``workers`` spawned processes; returns results by name.

    ``on_tick({"done": [...], "running": [...], "queued": [...]})`` is called when a job finishes and every
    ``tick_s`` seconds. The first failing job's exception is raised after the others finish or are cancelled.
    """
    _single_threaded_env()
    results: dict[str, object] = {}
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(fn, *args): name for name, args in jobs}
        pending = set(futures)
        order = [name for name, _ in jobs]
        while pending:
            finished, pending = wait(pending, timeout=tick_s, return_when=FIRST_COMPLETED)
            for fut in finished:
                err = fut.exception()
                if err is not None:
                    for other in pending:
                        other.cancel()
                    raise RuntimeError(f"study run {futures[fut]} failed: {type(err).__name__}: {err}") from err
                results[futures[fut]] = fut.result()
            # the pool marks a queued call "running" once it is handed to a worker's queue: show at most `workers`
            running = [n for n in order if n in {futures[f] for f in pending if f.running()}][:workers]
            queued = [n for n in order if n not in results and n not in running]
            on_tick({"done": [n for n in order if n in results], "running": running, "queued": queued})
    return results


def run_ray(fn: Callable, jobs: Sequence[Job], workers: int, on_tick: Callable[[dict], None],
            address: str | None = None, tick_s: float = 5.0) -> dict[str, object]:
    """The same as :func:`run_local` with each job a Ray task of one CPU. ``address`` joins a running cluster
    (``ray.init(address=...)``); without it a local Ray instance with ``workers`` CPUs is started and stopped."""
    try:
        import ray
    except ImportError as err:
        raise RayUnavailable("the Ray backend needs Ray: pip install 'pursuit[ray]' (or pip install 'ray>=2.9')") from err
    _single_threaded_env()
    started_here = not ray.is_initialized()
    if started_here:
        env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
        if address:
            ray.init(address=address, runtime_env=env, log_to_driver=False)
        else:
            # Ray nices its workers to 15; on a local instance the study is the foreground job, so do not
            os.environ.setdefault("RAY_worker_niceness", "0")
            ray.init(num_cpus=workers, runtime_env=env, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = {remote.remote(*args): name for name, args in jobs}
        order = [name for name, _ in jobs]
        results: dict[str, object] = {}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=tick_s)
            for ref in ready:
                try:
                    results[refs[ref]] = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - name the run, then re-raise
                    for other in pending:
                        ray.cancel(other)
                    raise RuntimeError(f"study run {refs[ref]} failed on Ray: {err}") from err
            waiting = [n for n in order if n not in results]
            # Ray does not say which tasks hold a CPU; the first `workers` unfinished ones do, in submission order
            on_tick({"done": [n for n in order if n in results], "running": waiting[:workers],
                     "queued": waiting[workers:]})
        return results
    finally:
        if started_here:
            ray.shutdown()

