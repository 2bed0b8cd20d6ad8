"""Learn layer, checkpoints: atomic writes of plain tensors and containers, loadable with
``torch.load(weights_only=True)``, and clear errors for truncated, foreign or incompatible files."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from pursuit.learn.migrate import migrate_v1, migrate_v2, migrate_v3, migrate_v4, migrate_v5

FORMAT = "pursuit-checkpoint"
FORMAT_VERSION = 6  # version 1 to 5 files are migrated on reading (learn/migrate.py)


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used; the message names the file and what is wrong."""


class UnreadableCheckpoint(CheckpointError):
    """The file is missing, truncated or corrupt (as opposed to a readable file of the wrong kind)."""


def save_checkpoint(path: str | Path, payload: dict[str, Any], kind: str, architecture: str,
                    keep_previous: str | Path | None = None) -> None:
    """Write ``payload`` atomically (temporary file in the same folder, then rename): a crash never leaves a
    half-written checkpoint under the final name. With ``keep_previous`` the file it replaces is kept under that
    name (a fallback should the new one ever be unreadable)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": FORMAT, "version": FORMAT_VERSION, "kind": kind, "architecture": architecture, **payload}
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save(data, fh)
            fh.flush()
            os.fsync(fh.fileno())
        if keep_previous is not None and path.exists():
            os.replace(path, keep_previous)
        os.replace(tmp, path)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err.__context__, KeyboardInterrupt) and not isinstance(err, KeyboardInterrupt):
            # a second Ctrl-C inside torch.save: its zip writer then fails on closing, and that error would hide the
            # interrupt that the command answers with exit status 130 (the temporary file is gone either way)
            raise err.__context__ from None
        raise


def load_checkpoint(path: str | Path, kind: str, architecture: str | None = None) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint` and check that it is what the caller expects.

    Raises:
        CheckpointError: missing, truncated or corrupt file; not a pursuit checkpoint; another format version;
            another kind (resume vs evaluation); another architecture.
    """
    path = Path(path)
    if not path.is_file():
        raise UnreadableCheckpoint(f"checkpoint {path} does not exist")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # noqa: BLE001 - torch raises many types for damaged files
        # torch's own message advises weights_only=False, which is unsafe and no help for a damaged file
        raise UnreadableCheckpoint(f"checkpoint {path} is truncated or corrupt and cannot be read "
                                   f"({type(err).__name__})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a pursuit checkpoint")
    if data.get("version") == 1:
        data = migrate_v1(data)
    if data.get("version") == 2:
        data = migrate_v2(data)
    if data.get("version") == 3:
        data = migrate_v3(data)
    if data.get("version") == 4:
        data = migrate_v4(data)
    if data.get("version") == 5:
        data = migrate_v5(data)
    if data.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format version {data.get('version')}; "
                              f"this pursuit reads versions 1 to {FORMAT_VERSION}")
    if data.get("kind") != kind:
        raise CheckpointError(f"{path} is a {data.get('kind')!r} checkpoint, expected {kind!r}")
    if architecture is not None and data.get("architecture") != architecture:
        raise CheckpointError(f"{path} was trained with architecture {data.get('architecture')!r}, "
                              f"but {architecture!r} was asked for")
    return data
