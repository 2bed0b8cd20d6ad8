"""Experiments layer, where the study's runs execute: a local process pool or Ray tasks. Both run the same
top-level function on the same plain-dict arguments, so they give the same results; only the scheduling differs.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from contextlib import contextmanager

from pursuit.learn.stopping import on_stop_signals, training_active
from pursuit.processes import die_with_parent, forkserver_context

log = logging.getLogger(__name__)
Job = tuple[str, tuple]  # (name, args of the function)
STOP_GRACE_S = 300.0  # how long running runs get to reach a window's end and save, after a stop signal


class RayUnavailable(RuntimeError):
    """The Ray backend was asked for but Ray is not installed."""


class StudyStopped(Exception):
    """The study stopped on a signal: ``done`` names the jobs that finished, ``interrupted`` those stopped at their
    last checkpoint (the same command resumes them)."""

    def __init__(self, signal_name: str, done: list[str], interrupted: list[str]) -> None:
        self.signal_name, self.done, self.interrupted = signal_name, done, interrupted
        super().__init__(f"stopped by {signal_name}: {len(done)} jobs finished; "
                         f"{len(interrupted)} were stopped at their last checkpoint ({', '.join(interrupted) or '-'})")

    def __reduce__(self):
        return type(self), (self.signal_name, self.done, self.interrupted)


class _Stop:
    """What the signal handler saw: the first signal's name, and whether a second one came."""

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self.at_once = False
        self.on_first: Callable[[], None] = lambda: None
        self.on_second: Callable[[], None] = lambda: None


@contextmanager
def _stop_on_signals() -> Iterator[_Stop]:
    """First SIGINT/SIGTERM: ``on_first`` (stop scheduling, ask the workers to save); second: ``on_second``."""
    stop = _Stop()

    def handle(name: str, n: int) -> None:
        if n == 1:
            stop.signal_name = name
            log.warning("%s: no new runs start; the running ones write their resume checkpoints and stop (up to "
                        "%.0f s; send it again to stop them at once)", name, STOP_GRACE_S)
            stop.on_first()
        else:
            stop.at_once = True
            stop.on_second()

    with on_stop_signals(handle):
        yield stop


def _worker_start() -> None:
    # A worker never outlives the study (SIGTERM when it dies, which makes a training run save and stop), and
    # Ctrl-C in the terminal, which reaches every process in the group, is for the study's process to handle.
    _single_threaded_env()
    die_with_parent(signal.SIGTERM, ignore_interrupt=True, busy=training_active, grace_s=STOP_GRACE_S)


def _single_threaded_env() -> None:
    # each worker runs one run with train.threads torch threads; BLAS pools beyond that only oversubscribe
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def run_local(fn: Callable, jobs: Sequence[Job], workers: int, on_tick: Callable[[dict], None],
              tick_s: float = 5.0) -> dict[str, object]:
    """Run ``fn(*args)`` for every job on a pool of ``workers`` processes; returns results by name.

    ``on_tick({"done": [...], "running": [...], "queued": [...]})`` is called when a job finishes and every
    ``tick_s`` seconds. The first failing job's exception is raised after the others finish or are cancelled.
    On SIGINT or SIGTERM no queued job starts, the workers get SIGTERM (a training run saves at its window's end
    and stops), they get ``STOP_GRACE_S`` to do so, and :class:`StudyStopped` is raised; a second signal kills
    them at once. No worker outlives this process, however it ends.
    """
    _single_threaded_env()
    results: dict[str, object] = {}
    order = [name for name, _ in jobs]
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=forkserver_context(fn.__module__), initializer=_worker_start)
    with _stop_on_signals() as stop:
        try:
            futures: dict = {}
            stop.on_first = lambda: _stop_workers(pool, futures, signal.SIGTERM)
            stop.on_second = lambda: _stop_workers(pool, futures, signal.SIGKILL)
            futures.update({pool.submit(fn, *args): name for name, args in jobs})
            if stop.signal_name is not None:  # a signal while the jobs were being submitted
                stop.on_first()
            pending = set(futures)
            deadline = None
            while pending:
                finished, pending = wait(pending, timeout=tick_s, return_when=FIRST_COMPLETED)
                for fut in finished:
                    if fut.cancelled():
                        continue
                    err = fut.exception()
                    if err is not None and stop.signal_name is None:
                        for other in pending:
                            other.cancel()
                        raise RuntimeError(f"study run {futures[fut]} failed: {type(err).__name__}: {err}") from err
                    if err is None:
                        results[futures[fut]] = fut.result()
                if stop.signal_name is not None:
                    deadline = deadline or time.monotonic() + STOP_GRACE_S
                    if stop.at_once or time.monotonic() > deadline:
                        _stop_workers(pool, futures, signal.SIGKILL)
                        break
                    continue
                # the pool marks a queued call "running" once it is handed to a worker's queue: show at most `workers`
                running = [n for n in order if n in {futures[f] for f in pending if f.running()}][:workers]
                queued = [n for n in order if n not in results and n not in running]
                on_tick({"done": [n for n in order if n in results], "running": running, "queued": queued})
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    if stop.signal_name is not None:
        raise StudyStopped(stop.signal_name, [n for n in order if n in results],
                           [futures[f] for f in futures if not f.cancelled() and futures[f] not in results])
    return results


def _stop_workers(pool: ProcessPoolExecutor, futures: dict, sig: int) -> None:
    """Cancel the queued jobs and send ``sig`` to every worker process of ``pool``."""
    for fut in futures:
        fut.cancel()
    for proc in list(getattr(pool, "_processes", {}).values()):  # the executor keeps no public list of them
        if proc.pid is not None and proc.is_alive():
            try:
                os.kill(proc.pid, sig)
            except ProcessLookupError:
                pass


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
        with _stop_on_signals() as stop:
            return _ray_jobs(ray, fn, jobs, workers, on_tick, tick_s, stop)
    finally:
        if started_here:
            ray.shutdown()


def _ray_jobs(ray, fn: Callable, jobs: Sequence[Job], workers: int, on_tick: Callable[[dict], None], tick_s: float,
              stop: _Stop) -> dict[str, object]:
    remote = ray.remote(num_cpus=1, max_retries=0)(fn)
    refs = {remote.remote(*args): name for name, args in jobs}
    order = [name for name, _ in jobs]
    results: dict[str, object] = {}
    pending = list(refs)
    # Ray stops a running task with KeyboardInterrupt: that run resumes from its last periodic checkpoint
    stop.on_first = lambda: [ray.cancel(ref) for ref in pending]
    stop.on_second = lambda: [ray.cancel(ref, force=True) for ref in pending]
    while pending and stop.signal_name is None:
        ready, pending = ray.wait(pending, num_returns=1, timeout=tick_s)
        for ref in ready:
            try:
                results[refs[ref]] = ray.get(ref)
            except Exception as err:  # noqa: BLE001 - name the run, then re-raise
                if stop.signal_name is not None:  # cancelled by the stop
                    continue
                for other in pending:
                    ray.cancel(other)
                raise RuntimeError(f"study run {refs[ref]} failed on Ray: {err}") from err
        waiting = [n for n in order if n not in results]
        # Ray does not say which tasks hold a CPU; the first `workers` unfinished ones do, in submission order
        on_tick({"done": [n for n in order if n in results], "running": waiting[:workers],
                 "queued": waiting[workers:]})
    if stop.signal_name is not None:
        raise StudyStopped(stop.signal_name, [n for n in order if n in results], [n for n in order if n not in results])
    return results
