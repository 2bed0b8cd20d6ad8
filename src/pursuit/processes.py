"""Child processes that never outlive their parent (imported by the world's and the study's workers).

A worker calls :func:`die_with_parent` first thing: on Linux the kernel then sends it a signal when its parent
dies, however the parent dies (even ``kill -9``), so no worker keeps training for hours as an orphan.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(sig: int = signal.SIGTERM, ignore_interrupt: bool = False,
                    busy: Callable[[], bool] = lambda: False, grace_s: float = 300.0) -> None:
    """Make this process end when its parent dies.

    Two mechanisms: on Linux the kernel sends ``sig`` at the parent's death (``PR_SET_PDEATHSIG``); and a watchdog
    thread exits the process once the parent is gone and ``busy()`` is false (waiting at most ``grace_s``). The
    second is needed because a worker that handles ``sig`` (a training run saves its checkpoint first) can then
    block for ever on a pool queue whose other end died with the parent.

    Args:
        sig: the signal to receive (SIGTERM lets a training worker save its resume checkpoint first).
        ignore_interrupt: ignore SIGINT, so that a Ctrl-C in the terminal (which reaches the whole process group)
            is handled by the parent alone, which then tells its workers what to do.
        busy: true while the process is doing work it should finish after the parent's death (e.g. saving).
        grace_s: the longest the watchdog waits for ``busy()`` to turn false.
    """
    if ignore_interrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        deadline = time.monotonic() + grace_s
        while busy() and time.monotonic() < deadline:
            time.sleep(0.2)
        print(f"pursuit worker {os.getpid()}: its parent process died; exiting", file=sys.stderr, flush=True)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="die-with-parent").start()
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if os.getppid() != parent:  # the parent died before the request took effect
        os.kill(os.getpid(), sig)


__all__ = ["die_with_parent"]
