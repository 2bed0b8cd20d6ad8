"""World, eye motor: the paper's Eq. 1 velocity-command model with position control (docs/world.md §3; units: docs/model.md §1).

    v̂(t+1) = clip(v̂(t) + a(t), ±v_max)          a from the 11-action set, deg/sample²
    θe(t+1) = clip(θe(t) + v̂(t+1), pan ±40°, tilt ±30°)

Axis order is always [pan, tilt]. Angles are in degrees, velocities in deg/sample (one sample = 40 ms).
At a position limit the component of v̂ that pushes outward is zeroed, so that the command and the measured
(encoder-difference) velocity agree while the eye is pinned (this project's choice, docs/world.md §3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pursuit.config import ConfigError, Validated, param

ACTIONS_DEG = (-1.6, -0.8, -0.4, -0.2, -0.1, 0.0, 0.1, 0.2, 0.4, 0.8, 1.6)  # Eq. 7, deg/sample²
N_ACTIONS = len(ACTIONS_DEG)
NO_OP = N_ACTIONS // 2  # index of the zero acceleration
_ACTIONS = np.asarray(ACTIONS_DEG, dtype=float)


@dataclass(frozen=True, kw_only=True)
class EyeConfig(Validated):
    """Limits and home of the right eye (paper, "Training and Testing Environment")."""

    velocity_limit_deg: float = param(3.0, low=0.0, low_open=True, doc="|v| limit per axis, deg/sample")
    pan_limit_deg: float = param(40.0, low=0.0, low_open=True, high=90.0, doc="|pan| limit, deg")
    tilt_limit_deg: float = param(30.0, low=0.0, low_open=True, high=90.0, doc="|tilt| limit, deg")
    home_deg: tuple[float, ...] = param((0.0, 0.0), doc="reset position [pan, tilt], deg")

    def _check(self) -> None:
        if len(self.home_deg) != 2:
            raise ConfigError(f"home_deg must have 2 elements [pan, tilt], got {len(self.home_deg)}")
        if np.any(np.abs(self.home_deg) > self.limits):
            raise ConfigError(f"home_deg = {self.home_deg} is outside the limits ±{tuple(self.limits)}")

    @property
    def limits(self) -> np.ndarray:
        """(2,) position limits [pan, tilt], deg."""
        return np.array([self.pan_limit_deg, self.tilt_limit_deg])


@dataclass(frozen=True)
class EyeState:
    """Batched eye state (new arrays each step; never mutated in place).

    Attributes:
        position_deg: (B, 2) float64 [pan, tilt], deg.
        velocity_deg: (B, 2) float64 commanded velocity v̂, deg/sample.
    """

    position_deg: np.ndarray
    velocity_deg: np.ndarray

    def state(self) -> dict[str, list]:
        """Checkpointable plain dict."""
        return {"position_deg": self.position_deg.tolist(), "velocity_deg": self.velocity_deg.tolist()}

    @classmethod
    def from_state(cls, state: dict[str, list]) -> "EyeState":
        return cls(np.asarray(state["position_deg"], float).reshape(-1, 2),
                   np.asarray(state["velocity_deg"], float).reshape(-1, 2))


def reset_eye(cfg: EyeConfig, batch: int) -> EyeState:
    """B eyes at home with zero velocity."""
    pos = np.broadcast_to(np.asarray(cfg.home_deg, dtype=float), (batch, 2)).copy()
    return EyeState(pos, np.zeros((batch, 2)))


def reset_eye_where(cfg: EyeConfig, state: EyeState, mask: np.ndarray) -> EyeState:
    """Reset the envs where ``mask`` (B,) bool is True to home, zero velocity; the others are kept."""
    home = reset_eye(cfg, len(mask))
    m = np.asarray(mask, dtype=bool)[:, None]
    return EyeState(np.where(m, home.position_deg, state.position_deg), np.where(m, 0.0, state.velocity_deg))


def action_deg(action_index: np.ndarray) -> np.ndarray:
    """Accelerations (deg/sample²) of integer action indexes (any shape) into :data:`ACTIONS_DEG`."""
    idx = np.asarray(action_index)
    if not np.issubdtype(idx.dtype, np.integer) or idx.size and (idx.min() < 0 or idx.max() >= N_ACTIONS):
        raise ValueError(f"action indexes must be integers in [0, {N_ACTIONS - 1}], got {idx!r}")
    return _ACTIONS[idx]


def step_eye(cfg: EyeConfig, state: EyeState, action_index: np.ndarray) -> EyeState:
    """One Eq. 1 step for B eyes.

    Args:
        cfg: eye limits.
        state: current positions and velocities, (B, 2) each.
        action_index: (B, 2) int indexes into :data:`ACTIONS_DEG` for [pan, tilt].

    Returns:
        The new state; |v| <= velocity limit and |θ| <= position limits always hold, and the velocity
        component pointing out of a limit the eye rests on is 0.
    """
    vmax, lim = cfg.velocity_limit_deg, cfg.limits
    vel = np.clip(state.velocity_deg + action_deg(action_index), -vmax, vmax)
    pos = np.clip(state.position_deg + vel, -lim, lim)
    outward = ((pos >= lim) & (vel > 0)) | ((pos <= -lim) & (vel < 0))
    return EyeState(pos, np.where(outward, 0.0, vel))


__all__ = [
    "ACTIONS_DEG",
    "N_ACTIONS",
    "EyeConfig",
    "EyeState",
    "action_deg",
    "reset_eye",
    "reset_eye_where",
    "step_eye",
]
