"""Learn layer, stopping on request: Ctrl-C (SIGINT) or SIGTERM asks a training run to stop cleanly.

The first signal sets a flag; the training loop sees it at the end of the current metrics window (at most
``train.log_every_it`` iterations later), writes every trial's resume checkpoint there and raises
:class:`TrainingStopped`. A window boundary is where a checkpoint holds everything (the window's running means are
empty), so ``train --resume`` then continues exactly as if the run had not stopped. A second signal stops at once
(``KeyboardInterrupt``); the run then resumes from its last periodic checkpoint.
"""

from __future__ import annotations

import logging
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class TrainingStopped(Exception):
    """Training stopped on a signal after writing the resume checkpoints of ``run_dirs`` at ``iteration``."""

    def __init__(self, run_dirs: list[Path], iteration: int, signal_name: str) -> None:
        self.run_dirs, self.iteration, self.signal_name = list(run_dirs), iteration, signal_name
        folders = " ".join(map(str, self.run_dirs))
        super().__init__(f"stopped by {signal_name} at iteration {iteration}; saved the resume checkpoint of "
                         f"{folders}")

    def __reduce__(self):  # so that it crosses a process pool intact
        return type(self), (self.run_dirs, self.iteration, self.signal_name)


@dataclass
class StopFlag:
    """Set by the first stop signal: its name (``"SIGINT"``), else None."""

    requested: str | None = None


_active = 0  # training loops running in this process (inside stop_on_signals)


def training_active() -> bool:
    """Whether a training loop of this process is running (it may be on its way to a checkpoint)."""
    return _active > 0


@contextmanager
def on_stop_signals(handle: Callable[[str, int], None]) -> Iterator[None]:
    """While inside, SIGINT and SIGTERM call ``handle(signal_name, n)``, n = 1 for the first signal, 2 for the next.

    Outside the main thread (where Python cannot install handlers) nothing is installed. A signal this process
    ignores stays ignored: a study's worker ignores Ctrl-C because its parent handles it, and so does a job started
    in the background.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    count = 0

    def handler(signum, frame) -> None:
        nonlocal count
        count += 1
        handle(signal.Signals(signum).name, count)

    handled = [s for s in STOP_SIGNALS if signal.getsignal(s) is not signal.SIG_IGN]
    previous = {s: signal.signal(s, handler) for s in handled}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@contextmanager
def stop_on_signals() -> Iterator[StopFlag]:
    """While inside: the first SIGINT/SIGTERM sets the yielded flag, a second raises ``KeyboardInterrupt``."""
    global _active
    flag = StopFlag()

    def handle(name: str, n: int) -> None:
        if n > 1:
            raise KeyboardInterrupt(f"second stop signal ({name})")
        flag.requested = name
        log.warning("%s: the run stops at the end of this metrics window, after writing its resume checkpoint "
                    "(send it again to stop at once)", name)

    _active += 1
    try:
        with on_stop_signals(handle):
            yield flag
    finally:
        _active -= 1


__all__ = ["STOP_SIGNALS", "StopFlag", "TrainingStopped", "on_stop_signals", "stop_on_signals", "training_active"]
