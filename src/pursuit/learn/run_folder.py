"""Learn layer, run folders: one writer at a time, and no leftovers from a killed writer.

A process that writes into a run folder (``train``, ``train --resume``, ``evaluate``, a study worker) holds an
exclusive ``flock`` on ``RUN/.lock`` while it works. A second writer is refused at once, with the holder's PID. The
operating system releases the lock when its holder dies, however it dies, so a stale lock never blocks.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

LOCK_FILE = ".lock"


class RunFolderBusy(RuntimeError):
    """Another process is writing into this run folder."""


@contextmanager
def hold_run_folder(run_dir: str | Path, purpose: str, hint: str = "") -> Iterator[Path]:
    """Hold the run folder's lock (creating the folder if needed) for the ``with`` block.

    Args:
        run_dir: the run folder.
        purpose: what the holder does (``"train"``, ``"evaluate"``), shown to a refused second writer.
        hint: another way out for the refused caller, appended to the message.

    Raises:
        RunFolderBusy: another process holds it; the message names its PID and purpose.
    """
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        from pursuit.config import ConfigError

        raise ConfigError(f"{run_dir} is a file, not a run folder; choose another --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    handle = open(run_dir / LOCK_FILE, "a+")  # noqa: SIM115 - held open for the lock's lifetime
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise RunFolderBusy(f"{run_dir} is in use by {holder}; wait for it to finish or stop it first{hint}") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"PID {os.getpid()} ({purpose})\n")
    handle.flush()
    try:
        yield run_dir
    finally:
        fcntl.flock(handle, fcntl.LOCK_UN)
        handle.close()


@contextmanager
def hold_run_folders(run_dirs: list[Path], purpose: str) -> Iterator[list[Path]]:
    """:func:`hold_run_folder` for several folders at once (all or none)."""
    with ExitStack() as stack:
        yield [stack.enter_context(hold_run_folder(d, purpose)) for d in run_dirs]


def remove_orphan_temporaries(run_dir: Path) -> list[Path]:
    """Delete the ``*.tmp`` files a writer killed mid-checkpoint left behind (call while holding the lock);
    returns what was removed."""
    found = [p for folder in (run_dir, run_dir / "checkpoints") if folder.is_dir() for p in folder.glob("*.tmp")]
    for path in found:
        path.unlink(missing_ok=True)
    return found


@contextmanager
def removed_on_failure(folders: list[Path]) -> Iterator[None]:
    """Remove ``folders`` if the block raises: the folders a run created before it could start (bad textures, no
    such device) are not left behind half-made."""
    try:
        yield
    except BaseException:
        for folder in folders:
            shutil.rmtree(folder, ignore_errors=True)
        raise


__all__ = ["LOCK_FILE", "RunFolderBusy", "hold_run_folder", "hold_run_folders", "remove_orphan_temporaries",
           "removed_on_failure"]
