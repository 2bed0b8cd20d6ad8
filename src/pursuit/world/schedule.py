"""World, curriculum: which session type runs at an iteration, when textures and eyes are reset, and where the
arm is parked in type-1 sessions (paper, "Training and Testing Environment"; docs/world.md §9).

Iterations ``it`` count from 0. Sessions are ``session_it`` long and alternate between

* type 1: the arm is parked out of view and the textured plane moves (exteroceptive motion);
* type 2: the arm babbles in front of the eye and the plane is still (self-generated motion).

Every ``reset_it`` iterations (including it = 0) a new texture is drawn and the eye returns to (0°, 0°) at rest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pursuit.config import ConfigError, Validated, param


@dataclass(frozen=True, kw_only=True)
class ScheduleConfig(Validated):
    """Training curriculum lengths, in iterations (40 ms each)."""

    RETIRED = {"total_it": "it was read by nothing; train.iterations sets a run's length"}

    session_it: int = param(5_000, low=1, doc="length of one session (type 1 or 2)")
    reset_it: int = param(500, low=1, doc="new texture + eye reset to home at rest every this many iterations")
    first_session_type: Literal[1, 2] = param(1, doc="type of the session that starts at it = 0")

    def _check(self) -> None:
        if self.session_it % self.reset_it:
            # A reset period that does not divide the session would let one texture span two session types.
            raise ConfigError(f"session_it = {self.session_it} must be a multiple of reset_it = {self.reset_it}")

def session_index(cfg: ScheduleConfig, it: int | np.ndarray) -> int | np.ndarray:
    """0-based session number of iteration ``it`` (scalar or array)."""
    return np.asarray(it) // cfg.session_it if isinstance(it, np.ndarray) else it // cfg.session_it


def session_type(cfg: ScheduleConfig, it: int | np.ndarray) -> int | np.ndarray:
    """Session type (1 or 2) at iteration ``it`` >= 0 (scalar int or int array of the same shape)."""
    other = 3 - cfg.first_session_type
    odd = session_index(cfg, it) % 2
    if isinstance(odd, np.ndarray):
        return np.where(odd == 1, other, cfg.first_session_type)
    return other if odd else cfg.first_session_type


def is_reset(cfg: ScheduleConfig, it: int | np.ndarray) -> bool | np.ndarray:
    """True at iterations where a new texture is drawn and the eye is reset (every multiple of ``reset_it``)."""
    return np.asarray(it) % cfg.reset_it == 0 if isinstance(it, np.ndarray) else it % cfg.reset_it == 0


def is_session_start(cfg: ScheduleConfig, it: int | np.ndarray) -> bool | np.ndarray:
    """True at the first iteration of a session (the arm switches between parked and babbling)."""
    return np.asarray(it) % cfg.session_it == 0 if isinstance(it, np.ndarray) else it % cfg.session_it == 0


def reset_index(cfg: ScheduleConfig, it: int) -> int:
    """Which reset period (0-based) ``it`` lies in, e.g. to key the texture draw."""
    return it // cfg.reset_it


@dataclass(frozen=True, kw_only=True)
class ArmRestConfig(Validated):
    """Parked arm pose for type-1 sessions: lowered beside the body, below the right eye's field of view.

    [PROPOSED] shoulder pitch 0 (arm hanging down), roll 20 (away from the torso), yaw 0, elbow 20 deg; the world
    layer should check with the renderer that no arm pixel is visible for any eye pose within the limits.
    """

    pose_deg: tuple[float, ...] = param((0.0, 20.0, 0.0, 20.0), doc="shoulder pitch, roll, yaw, elbow, deg")

    def _check(self) -> None:
        if len(self.pose_deg) != 4:
            raise ConfigError(f"pose_deg must have 4 elements, got {len(self.pose_deg)}")

    @property
    def pose(self) -> np.ndarray:
        """(4,) parked arm pose, deg."""
        return np.asarray(self.pose_deg, dtype=float)


ARM_REST_DEG = ArmRestConfig().pose_deg

__all__ = [
    "ARM_REST_DEG",
    "ArmRestConfig",
    "ScheduleConfig",
    "is_reset",
    "is_session_start",
    "reset_index",
    "session_index",
    "session_type",
]
