"""Senses, proprioception: what the motor encoders report (paper, "Visual and Proprioceptive Features").

The 16 numbers are [theta_arm (4), dtheta_arm (4), ddtheta_arm (4), theta_eye (2), dtheta_eye (2)]: positions in
degrees, velocities and accelerations as first and second differences of the encoder readings per iteration
(deg/sample, deg/sample^2). Normalisation statistics (means and SDs over babbling) are in :data:`PROPRIO_NAMES`
order and are applied by the encoder/controller, which owns running statistics.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PROPRIO_NAMES = (
    [f"arm_pos_{j}" for j in ("sp", "sr", "sy", "el")]
    + [f"arm_vel_{j}" for j in ("sp", "sr", "sy", "el")]
    + [f"arm_acc_{j}" for j in ("sp", "sr", "sy", "el")]
    + ["eye_pos_pan", "eye_pos_tilt", "eye_vel_pan", "eye_vel_tilt"]
)
N_PROPRIO = len(PROPRIO_NAMES)  # 16
N_ARM_READINGS = 12  # arm position, velocity, acceleration lead the 16 numbers


@dataclass
class EncoderReadings:
    """The last two arm readings and the last eye reading, enough for first and second differences.

    Attributes:
        arm_deg: (3, 4) arm encoder readings at t-2, t-1, t (deg).
        eye_deg: (2, 2) eye encoder readings [pan, tilt] at t-1, t (deg).
    """

    arm_deg: np.ndarray
    eye_deg: np.ndarray


def start_readings(arm_deg: np.ndarray, eye_deg: np.ndarray) -> EncoderReadings:
    """Readings at rest: the history repeats the current pose, so all differences start at zero."""
    arm = np.asarray(arm_deg, dtype=np.float64)
    eye = np.asarray(eye_deg, dtype=np.float64)
    return EncoderReadings(arm_deg=np.stack([arm] * 3), eye_deg=np.stack([eye] * 2))


def push_readings(readings: EncoderReadings, arm_deg: np.ndarray, eye_deg: np.ndarray) -> EncoderReadings:
    """Shift in the readings of a new iteration."""
    arm = np.concatenate([readings.arm_deg[1:], np.asarray(arm_deg, np.float64)[None]])
    eye = np.concatenate([readings.eye_deg[1:], np.asarray(eye_deg, np.float64)[None]])
    return EncoderReadings(arm_deg=arm, eye_deg=eye)


def proprioception(readings: EncoderReadings) -> np.ndarray:
    """The 16-number proprioceptive vector (see module docstring), float32."""
    a = readings.arm_deg
    vel = a[2] - a[1]
    acc = a[2] - 2 * a[1] + a[0]
    e = readings.eye_deg
    return np.concatenate([a[2], vel, acc, e[1], e[1] - e[0]]).astype(np.float32)


def read_arm_as_parked(proprio: np.ndarray, rest_deg) -> np.ndarray:
    """The readings (..., 16) with the arm's replaced by those of an arm parked at ``rest_deg`` (4,) deg: its pose,
    zero velocity and acceleration; the eye's readings stay real. What the vision-only test gives the learner
    (docs/model.md §9.1), and what ``train.arm_dropout`` gives it on some training steps (docs/controller.md)."""
    out = np.array(proprio, dtype=np.float32, copy=True)
    out[..., :4] = np.asarray(rest_deg, np.float32)
    out[..., 4:N_ARM_READINGS] = 0.0
    return out
