"""Child processes that never outlive their parent (imported by the world's and the study's workers).

A worker calls :func:`die_with_parent` first thing: on Linux the kernel then sends it a signal when its parent
dies, however the parent dies (even ``kill -9``), so no worker keeps training for hours as an orphan.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import multiprocessing.connection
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
    block for ever on a pool queue whose other end died with the parent. A worker forked by a multiprocessing
    "forkserver" has the server as its parent: there "parent" is the process that asked for the worker, whose
    death the watchdog sees on its sentinel, and the watchdog sends ``sig`` itself.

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
    # A worker of the "forkserver" start method is the server's child, not its requester's; the kernel cannot tell
    # it of the requester's death, but the requester's sentinel (a pipe it holds open) can.
    requester = multiprocessing.parent_process()
    forked_by_server = requester is not None and requester.pid != parent

    def watch() -> None:
        if forked_by_server:
            multiprocessing.connection.wait([requester.sentinel])
            os.kill(os.getpid(), sig)  # what the kernel sends below when the parent itself dies
        else:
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


def forkserver_context(*modules: str) -> multiprocessing.context.BaseContext:
    """The "forkserver" start method with ``modules`` (and so torch) imported once, in the server: each worker is then
    a fork of that process rather than a fresh interpreter that imports torch again (about 2.3 s of CPU each,
    docs/speed.md, "Study workers forked from a server"). The server is a single-threaded process that runs no
    torch operation, so the fork is safe. It starts with the first process and serves every later one that this
    process starts, in the environment it was started in; it exits when this process and its workers have."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(modules))
    return ctx


__all__ = ["die_with_parent", "forkserver_context"]
