"""Experiments layer, frequency response (paper Figs. 8–9; docs/model.md §9.3): the hand moves along a sinusoid
of ±6° in pan relative to the eye; the eye's velocity gain and phase come from sine fits at the known frequency.

The arm has no joint that moves the hand purely in pan, so the arm trajectory is solved by damped least squares
on our own kinematics: the palm centre's direction from the eye follows (pan₀ + A·sin 2πft, tilt₀) to 1e-3°.
"""

from __future__ import annotations

import numpy as np

from pursuit.experiments.stats import phase_difference_deg, sine_fit
from pursuit.world.kinematics import Kinematics


def palm_direction_deg(kin: Kinematics, arm_deg: np.ndarray) -> np.ndarray:
    """Eye angles (B,2) [pan, tilt] deg that fixate the palm centre for arm poses (B,4) deg."""
    return kin.gaze_angles_to_point(kin.palm_center(arm_deg))


def sinusoid_arm_trajectory(kin: Kinematics, start_arm_deg: np.ndarray, amplitude_deg: float,
                            cycles_per_sample: float, n_samples: int, iterations: int = 40,
                            tol_deg: float = 1e-3) -> np.ndarray:
    """Arm poses (T,4) deg whose palm direction is (pan₀ + A sin(2π f t), tilt₀), t = 0..T-1 samples.

    Minimum-norm Gauss–Newton steps from ``start_arm_deg`` (numerical Jacobian, all samples at once) keep the
    arm near its start pose. Raises ValueError when the sinusoid is out of the arm's reach.
    """
    t = np.arange(n_samples)
    base = palm_direction_deg(kin, np.asarray(start_arm_deg, float)[None])[0]
    want = np.tile(base, (n_samples, 1))
    want[:, 0] += amplitude_deg * np.sin(2 * np.pi * cycles_per_sample * t)
    q = np.tile(np.asarray(start_arm_deg, float), (n_samples, 1))
    h = 1e-3
    for _ in range(iterations):
        now = palm_direction_deg(kin, q)
        err = want - now
        if np.abs(err).max() < tol_deg:
            return q
        jac = np.stack([(palm_direction_deg(kin, q + h * np.eye(4)[j]) - now) / h for j in range(4)], -1)  # (T,2,4)
        jjt = jac @ jac.transpose(0, 2, 1) + 1e-6 * np.eye(2)
        q = q + np.einsum("tji,tj->ti", jac, np.linalg.solve(jjt, err[..., None])[..., 0])
    raise ValueError(f"the ±{amplitude_deg}° pan sinusoid is out of the arm's reach from {start_arm_deg} "
                     f"(residual {np.abs(want - palm_direction_deg(kin, q)).max():.3g}°)")


def response(target_velocity: np.ndarray, eye_velocity: np.ndarray, cycles_per_sample: float) -> dict:
    """Gain and phase of the eye's pan velocity against the target's, skipping the first cycle.

    Args:
        target_velocity, eye_velocity: (T, 2) deg/sample [pan, tilt].
    Returns:
        gain = A_eye / A_target, phase_deg = φ_eye − φ_target (negative: the eye lags), the fitted amplitudes
        and the tilt velocity's RMS (cross-talk).
    """
    skip = int(round(1 / cycles_per_sample))
    tv, ev = target_velocity[skip:, 0], eye_velocity[skip:, 0]
    fit = sine_fit(np.stack([tv, ev]), cycles_per_sample)
    a_t, a_e = float(fit["amplitude"][0]), float(fit["amplitude"][1])
    return {"gain": a_e / a_t if a_t > 0 else float("nan"),
            "phase_deg": float(phase_difference_deg(fit["phase_rad"][1], fit["phase_rad"][0], unit="rad")),
            "target_amplitude": a_t, "eye_amplitude": a_e,
            "tilt_rms": float(np.sqrt(np.mean(eye_velocity[skip:, 1] ** 2)))}
