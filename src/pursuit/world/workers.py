"""World layer, worker processes: one :class:`~pursuit.world.scene.World` per spawned process, so that the worlds of
several trials render on other cores while the learner computes (``train_trials(..., world_processes=True)``).

A :class:`WorldProcess` answers the calls the training loop makes on a World (``observe``, ``step``, ``state``,
``load_state``, ``close``); ``step`` can also be split into :meth:`WorldProcess.send_step` and
:meth:`WorldProcess.recv_step`, so the caller does other work while the world moves and renders. Per step one
message goes each way: the two action indices there, the :class:`~pursuit.world.scene.WorldStep` back (two 55x55
windows and a few vectors, pickled once). The world in the worker is the same object with the same seed, so a
trial's results do not depend on where its world runs.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
import traceback
from typing import Any

import numpy as np

from pursuit.world.scene import World, WorldConfig, WorldStep


class WorldProcessError(RuntimeError):
    """The world in a worker process failed (the message carries its traceback) or the worker died."""


def _serve(conn, cfg: WorldConfig, seed: int) -> None:
    """Worker main loop: build the world, then answer (method, args) messages until ``close``."""
    from pursuit.processes import die_with_parent

    die_with_parent(ignore_interrupt=True)  # the training process decides when its worlds stop
    try:
        world = World(cfg, seed=seed)
    except Exception:  # noqa: BLE001 - the parent raises it with the traceback
        conn.send(("error", traceback.format_exc()))
        return
    conn.send(("ok", None))
    while True:
        name, args = conn.recv()
        try:
            t0 = time.perf_counter()
            result = getattr(world, name)(*args)
            busy = time.perf_counter() - t0
        except Exception:  # noqa: BLE001
            conn.send(("error", traceback.format_exc()))
            continue
        conn.send(("ok", (result, busy)))
        if name == "close":
            return


class WorldProcess:
    """A World in its own spawned process (see the module docstring).

    Args:
        cfg, seed: as for :class:`~pursuit.world.scene.World`.

    Attributes:
        busy_s: seconds the worker spent inside world calls so far (its share of the work, for overlap figures).
    """

    def __init__(self, cfg: WorldConfig, seed: int, wait: bool = True) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        # one BLAS / OpenMP thread per worker: the cores belong to the learner and the other worlds
        env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
        os.environ.update({k: "1" for k in env})
        try:
            self._proc = ctx.Process(target=_serve, args=(child, cfg, seed), daemon=True, name=f"world-{seed}")
            self._proc.start()
        finally:
            for k, v in env.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        child.close()
        self.cfg, self.seed, self.busy_s = cfg, seed, 0.0
        self._pending: str | None = "start"
        if wait:
            self.wait_started()

    def wait_started(self) -> None:
        """Wait until the worker has built its world (raises its error if it could not). The constructor waits
        unless given ``wait=False``, so that several workers start side by side; any call waits first."""
        if self._pending == "start":
            self._pending = None
            self._receive("start")

    def _receive(self, what: str) -> Any:
        try:
            status, payload = self._conn.recv()
        except (EOFError, ConnectionError) as err:
            raise WorldProcessError(f"the world process of seed {self.seed} died during {what} "
                                    f"(exit code {self._proc.exitcode})") from err
        if status == "error":
            raise WorldProcessError(f"the world process of seed {self.seed} failed during {what}:\n{payload}")
        if payload is None:
            return None
        result, busy = payload
        self.busy_s += busy
        return result

    def _call(self, name: str, *args) -> Any:
        self.wait_started()
        if self._pending is not None:
            raise WorldProcessError(f"call {name}() while a step of seed {self.seed} is in flight: recv_step() first")
        self._conn.send((name, args))
        return self._receive(name)

    def send_step(self, action_index: np.ndarray) -> None:
        """Start :meth:`World.step` in the worker and return at once."""
        self.wait_started()
        if self._pending is not None:
            raise WorldProcessError(f"send_step() twice without recv_step() (seed {self.seed})")
        self._conn.send(("step", (np.asarray(action_index),)))
        self._pending = "step"

    def recv_step(self) -> WorldStep:
        """Wait for the step started by :meth:`send_step`."""
        self.wait_started()
        if self._pending is None:
            raise WorldProcessError(f"recv_step() without send_step() (seed {self.seed})")
        self._pending = None
        return self._receive("step")

    @property
    def in_flight(self) -> bool:
        return self._pending == "step"

    def step(self, action_index: np.ndarray) -> WorldStep:
        self.send_step(action_index)
        return self.recv_step()

    def observe(self) -> WorldStep:
        return self._call("observe")

    def state(self) -> dict:
        return self._call("state")

    def load_state(self, st: dict) -> None:
        self._call("load_state", st)

    def start(self, seed: int, iteration: int = 0) -> None:
        self._call("start", seed, iteration)

    def close(self) -> None:
        if not self._proc.is_alive():
            return
        try:
            self.wait_started()
            if self._pending is not None:
                self.recv_step()
            self._call("close")
        except WorldProcessError:
            pass
        self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.terminate()
        self._conn.close()


def start_world_processes(specs: list[tuple[WorldConfig, int]]) -> list[WorldProcess]:
    """One :class:`WorldProcess` per (cfg, seed), all started before any is waited for, so that the worlds build
    side by side; if one cannot start, all are closed and its error is raised."""
    workers: list[WorldProcess] = []
    try:
        workers.extend(WorldProcess(cfg, seed, wait=False) for cfg, seed in specs)
        for worker in workers:
            worker.wait_started()
    except BaseException:
        for worker in workers:
            worker.close()
        raise
    return workers


__all__ = ["WorldProcess", "WorldProcessError", "start_world_processes"]
