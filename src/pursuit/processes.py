"""Child processes that never outlive their parent (imported by the world's and the study's workers).

A worker calls :func:`die_with_parent` first thing: on Linux the kernel then sends it a signal when its parent
dies, however the parent dies (even ``kill -9``), so no worker keeps training for hours as an orphan.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent(sig: int = signal.SIGTERM, ignore_interrupt: bool = False) -> None:
    """Ask the kernel for ``sig`` when this process's parent dies (Linux; elsewhere nothing happens).

    Args:
        sig: the signal to receive (SIGTERM lets a training worker save its resume checkpoint first).
        ignore_interrupt: ignore SIGINT, so that a Ctrl-C in the terminal (which reaches the whole process group)
            is handled by the parent alone, which then tells its workers what to do.
    """
    if ignore_interrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
    if os.getppid() == 1:  # the parent died before the request took effect
        os.kill(os.getpid(), sig)


__all__ = ["die_with_parent"]
