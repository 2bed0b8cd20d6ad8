"""World, arm motion: Corke's ``mstraj`` (linear segments joined by quintic blends) and the endless babbling
trajectory of the arm around its home pose (paper, "Training and Testing Environment"; docs/world.md §8.1-8.2).

All angles are in degrees, times in seconds; one sample = one iteration = ``dt`` (40 ms).
Times are handled as integer sample counts so that ``ceil`` is never fooled by float round-off
(0.2 / 0.04 = 5.000000000000001 would otherwise round up to 6 samples).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pursuit.config import ConfigError, Validated, param
from pursuit.rng import numpy_state, set_numpy_state

N_JOINTS = 4  # shoulder pitch, roll, yaw, elbow
_EPS = 1e-9  # slack for ceil() of a ratio that is an integer up to round-off


def _ceil_samples(seconds: np.ndarray | float, dt: float) -> np.ndarray:
    """Number of samples needed to cover ``seconds`` (ceil with round-off slack)."""
    return np.ceil(np.asarray(seconds, dtype=float) / dt - _EPS).astype(int)


def quintic(q0: np.ndarray, q1: np.ndarray, n_steps: int, qd0: np.ndarray, qd1: np.ndarray, dt: float) -> np.ndarray:
    """Quintic blend (RTB ``jtraj``) from q0 to q1 over ``n_steps`` samples, zero boundary accelerations.

    Args:
        q0, q1: (J,) start and end positions, deg.
        n_steps: blend duration in samples (T_b = n_steps * dt).
        qd0, qd1: (J,) boundary velocities, deg/s.
        dt: sample period, s.

    Returns:
        (n_steps + 1, J) positions at u = 0, 1/n, ..., 1 (the first row is q0).
    """
    tb = n_steps * dt
    u = np.linspace(0.0, 1.0, n_steps + 1)[:, None] if n_steps > 0 else np.zeros((1, 1))
    delta = q1 - q0
    a = 6 * delta - 3 * (qd0 + qd1) * tb
    b = -15 * delta + (8 * qd0 + 7 * qd1) * tb
    c = 10 * delta - (6 * qd0 + 4 * qd1) * tb
    e = qd0 * tb
    return (((a * u + b) * u + c) * u * u + e) * u + q0


@dataclass
class MstrajState:
    """Where an (unfinished) mstraj stands after some segments; enough to append the next one.

    Attributes:
        q_prev: (J,) the via point just passed (target of the last segment), deg.
        qd_prev: (J,) constant velocity of the last segment's linear part, deg/s.
        q_last: (J,) the last sample produced, deg.
        first: True before the first segment (which gets half a blend only).
    """

    q_prev: np.ndarray
    qd_prev: np.ndarray
    q_last: np.ndarray
    first: bool = True


def segment_samples(dq: np.ndarray, n_blend: int, n_acc: int, qd_max: np.ndarray, dt: float) -> int:
    """Segment duration in samples for a speed-limited move ``dq`` (J,) deg (docs/world.md §8.2).

    The slowest axis sets the time (blend + linear time, each a whole number of samples); every segment lasts
    at least two blend times so that it has some linear motion.
    """
    n_lin = _ceil_samples(np.abs(dq) / qd_max, dt)
    n_seg = int(np.max(n_blend + n_lin))
    return max(n_seg, 2 * n_acc)


def mstraj_segment(state: MstrajState, via: np.ndarray, n_acc: int, qd_max: np.ndarray, dt: float) -> np.ndarray:
    """Append one segment (blend into it, then its linear part) towards ``via`` (J,); updates ``state``.

    Returns:
        (n, J) new samples, deg.
    """
    n_acc2 = -(-n_acc // 2)  # ceil(n_acc / 2)
    n_blend = n_acc2 if state.first else n_acc
    dq = via - state.q_prev
    n_seg = segment_samples(dq, n_blend, n_acc, qd_max, dt)
    qd = dq / (n_seg * dt)
    blend = quintic(state.q_last, state.q_prev + n_acc2 * dt * qd, n_blend, state.qd_prev, qd, dt)[1:]
    s = np.arange(n_acc2 + 1, n_seg - n_acc2 + 1)[:, None] / n_seg
    linear = (1 - s) * state.q_prev + s * via
    out = np.concatenate([blend, linear], axis=0)
    state.q_prev, state.qd_prev, state.q_last, state.first = via.copy(), qd, out[-1].copy(), False
    return out


def mstraj(
    via: np.ndarray,
    dt: float,
    t_acc: float,
    qd_max: np.ndarray | float,
    q0: np.ndarray,
    qd0: np.ndarray | None = None,
    qdf: np.ndarray | None = None,
) -> np.ndarray:
    """Multi-segment multi-axis trajectory, speed-limited form of RTB ``mstraj`` (docs/world.md §8.2).

    With ``t_acc > 0`` the path cuts the corners, so the via points are not reached; the last one is.

    Args:
        via: (M, J) via points, deg.
        dt: sample period, s.
        t_acc: blend time, s (rounded up to whole samples; must be > 0).
        qd_max: (J,) or scalar speed limit per axis, deg/s.
        q0: (J,) start position, deg (the output does not repeat it).
        qd0, qdf: (J,) initial and final velocities, deg/s (default 0).

    Returns:
        (T, J) positions at t = dt, 2 dt, ..., deg.
    """
    via = np.atleast_2d(np.asarray(via, dtype=float))
    n_j = via.shape[1]
    q0 = np.asarray(q0, dtype=float).reshape(n_j)
    qd_max = np.broadcast_to(np.asarray(qd_max, dtype=float), (n_j,))
    n_acc = int(_ceil_samples(t_acc, dt))
    if n_acc < 1 or np.any(qd_max <= 0):
        raise ValueError(f"mstraj needs t_acc > 0 and qd_max > 0, got t_acc={t_acc}, qd_max={qd_max}")
    zero = np.zeros(n_j)
    state = MstrajState(q0.copy(), zero if qd0 is None else np.asarray(qd0, float), q0.copy())
    parts = [mstraj_segment(state, v, n_acc, qd_max, dt) for v in via]
    qdf = zero if qdf is None else np.asarray(qdf, float)
    parts.append(quintic(state.q_last, state.q_prev, -(-n_acc // 2), state.qd_prev, qdf, dt)[1:])
    return np.concatenate(parts, axis=0)


@dataclass(frozen=True, kw_only=True)
class BabbleConfig(Validated):
    """Arm motor babbling: uniform via points around the home pose fed to mstraj (docs/world.md §8.1)."""

    home_deg: tuple[float, ...] = param((-82.0, 22.0, 40.0, 90.0), doc="home pose: shoulder pitch, roll, yaw, elbow")
    amplitude_deg: float = param(12.0, low=0.0, low_open=True, doc="via points ~ U(home - a, home + a) per joint")
    dt_s: float = param(0.04, low=0.0, low_open=True, doc="sample period (one iteration)")
    t_acc_s: float = param(0.2, low=0.0, low_open=True, doc="mstraj blend time (rounded up to whole samples)")
    qd_max_deg_s: tuple[float, ...] = param(
        (17.0,), low=0.0, low_open=True,
        doc="mstraj speed limit, one value or one per joint; 17 deg/s gives target eye-velocity SDs of 0.74/0.65 "
        "deg/sample (pan/tilt) against the paper's 0.73/0.64",
    )
    chunk_via: int = param(64, low=1, doc="via points drawn each time the lazy trajectory runs out")

    def _check(self) -> None:
        if len(self.home_deg) != N_JOINTS:
            raise ConfigError(f"home_deg must have {N_JOINTS} elements, got {len(self.home_deg)}")
        if len(self.qd_max_deg_s) not in (1, N_JOINTS):
            raise ConfigError(f"qd_max_deg_s must have 1 or {N_JOINTS} elements, got {len(self.qd_max_deg_s)}")

    @property
    def home(self) -> np.ndarray:
        """(J,) home pose, deg."""
        return np.asarray(self.home_deg, dtype=float)

    @property
    def qd_max(self) -> np.ndarray:
        """(J,) speed limit, deg/s."""
        return np.broadcast_to(np.asarray(self.qd_max_deg_s, dtype=float), (N_JOINTS,)).copy()

    @property
    def n_acc(self) -> int:
        """Blend time in samples."""
        return int(_ceil_samples(self.t_acc_s, self.dt_s))


def draw_via(cfg: BabbleConfig, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, J) via points, each joint ~ U(home - amplitude, home + amplitude), deg."""
    return rng.uniform(cfg.home - cfg.amplitude_deg, cfg.home + cfg.amplitude_deg, size=(n, N_JOINTS))


class Babbler:
    """Endless, lazily extended babbling trajectory of one arm (stream ``world.babble``).

    Samples are produced segment by segment with :func:`mstraj_segment`, so the output equals ``mstraj`` over the
    same via points without the final blend. Via points are drawn ``chunk_via`` at a time; ``next_sample`` is a
    buffer read (about a microsecond). ``state()`` is a plain dict (lists, floats, the generator state) and
    ``Babbler.from_state`` resumes bit-for-bit.

    Speed (for calibrating ``qd_max_deg_s``): the linear parts move at <= qd_max per joint; RTB's blends overshoot
    it by up to 1.5x in the first half blend, and by up to 1 + 1.875/n_acc inside when the blend is an odd number
    of samples (the half blend is rounded up), e.g. 1.375x at the default 5 samples.

    Args:
        cfg: babbling settings.
        rng: the generator that draws via points (owned by the babbler from now on).
        q0: (J,) start pose, deg (default: home); the start velocity is 0.
    """

    def __init__(self, cfg: BabbleConfig, rng: np.random.Generator, q0: np.ndarray | None = None) -> None:
        self.cfg = cfg
        self.rng = rng
        self.restart(q0)

    def restart(self, q0: np.ndarray | None = None) -> None:
        """Start a new trajectory at ``q0`` (J,) deg (default home) at rest; pending samples are dropped."""
        q = self.cfg.home if q0 is None else np.asarray(q0, dtype=float).reshape(N_JOINTS)
        self._mst = MstrajState(q.copy(), np.zeros(N_JOINTS), q.copy(), first=True)
        self._buf = np.zeros((0, N_JOINTS))
        self._pos = 0

    def _extend(self) -> None:
        via = draw_via(self.cfg, self.rng, self.cfg.chunk_via)
        cfg = self.cfg
        parts = [self._buf[self._pos :]]
        parts += [mstraj_segment(self._mst, v, cfg.n_acc, cfg.qd_max, cfg.dt_s) for v in via]
        self._buf, self._pos = np.concatenate(parts, axis=0), 0
        self._buf.setflags(write=False)  # next_sample hands out views

    def next_sample(self) -> np.ndarray:
        """The next arm pose (J,) deg (a read-only view into the buffer)."""
        if self._pos >= len(self._buf):
            self._extend()
        q = self._buf[self._pos]
        self._pos += 1
        return q

    def take(self, n: int) -> np.ndarray:
        """The next ``n`` poses as a new (n, J) array, deg."""
        while len(self._buf) - self._pos < n:
            self._extend()
        out = self._buf[self._pos : self._pos + n].copy()
        self._pos += n
        return out

    def state(self) -> dict[str, Any]:
        """Checkpointable state: plain Python containers only."""
        return {
            "rng": numpy_state(self.rng),
            "pending": self._buf[self._pos :].tolist(),
            "q_prev": self._mst.q_prev.tolist(),
            "qd_prev": self._mst.qd_prev.tolist(),
            "q_last": self._mst.q_last.tolist(),
            "first": bool(self._mst.first),
        }

    @classmethod
    def from_state(cls, cfg: BabbleConfig, state: dict[str, Any]) -> "Babbler":
        """Rebuild a babbler saved with :meth:`state`."""
        rng = np.random.Generator(np.random.PCG64())
        set_numpy_state(rng, state["rng"])
        out = cls(cfg, rng)
        out._mst = MstrajState(
            np.asarray(state["q_prev"], float), np.asarray(state["qd_prev"], float),
            np.asarray(state["q_last"], float), bool(state["first"]),
        )
        out._buf = np.asarray(state["pending"], dtype=float).reshape(-1, N_JOINTS)
        return out


class BatchBabbler:
    """B independent babblers stepped together; ``next_sample`` returns (B, J) deg.

    Args:
        cfg: babbling settings.
        rngs: one generator per env (e.g. ``numpy_stream(seed, f"world.babble.{b}")``).
    """

    def __init__(self, cfg: BabbleConfig, rngs: list[np.random.Generator]) -> None:
        self.cfg = cfg
        self.babblers = [Babbler(cfg, r) for r in rngs]

    def __len__(self) -> int:
        return len(self.babblers)

    def next_sample(self) -> np.ndarray:
        """(B, J) next poses, deg."""
        return np.stack([b.next_sample() for b in self.babblers])

    def restart(self, index: int, q0: np.ndarray | None = None) -> None:
        """Restart env ``index`` at ``q0`` (default home)."""
        self.babblers[index].restart(q0)

    def state(self) -> list[dict[str, Any]]:
        return [b.state() for b in self.babblers]

    @classmethod
    def from_state(cls, cfg: BabbleConfig, state: list[dict[str, Any]]) -> "BatchBabbler":
        out = cls(cfg, [])
        out.babblers = [Babbler.from_state(cfg, s) for s in state]
        return out


def babble_trajectory(cfg: BabbleConfig, rng: np.random.Generator, n_samples: int) -> np.ndarray:
    """A fixed babbling trajectory of ``n_samples`` poses starting at home (e.g. a test trajectory).

    Returns:
        (n_samples, J) poses, deg; the first row is one sample after home.
    """
    return Babbler(cfg, rng).take(n_samples)


__all__ = [
    "BabbleConfig",
    "Babbler",
    "BatchBabbler",
    "MstrajState",
    "babble_trajectory",
    "draw_via",
    "mstraj",
    "mstraj_segment",
    "quintic",
    "segment_samples",
]
