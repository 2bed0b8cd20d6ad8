"""Frequency-response arm trajectories and fits; the moving wrist of the appearance test."""

import numpy as np
import pytest

from pursuit.experiments.analyses import on_hand_fraction
from pursuit.experiments.frequency import palm_direction_deg, response, sinusoid_arm_trajectory
from pursuit.world.kinematics import Kinematics
from pursuit.world.robot import RobotConfig, build_robot_model


@pytest.fixture(scope="module")
def kin():
    return Kinematics(build_robot_model(RobotConfig()))


def test_the_solved_arm_swings_the_palm_in_pan_only(kin):
    home = np.asarray(RobotConfig().home_arm_deg, float)
    f = 1.0 * 0.04
    arm = sinusoid_arm_trajectory(kin, home, 6.0, f, 60)
    d = palm_direction_deg(kin, arm)
    t = np.arange(60)
    np.testing.assert_allclose(d[:, 0] - d[0, 0], 6.0 * np.sin(2 * np.pi * f * t), atol=2e-3)
    np.testing.assert_allclose(d[:, 1], d[0, 1], atol=2e-3)


def test_an_unreachable_sinusoid_is_an_error(kin):
    with pytest.raises(ValueError, match="out of the arm's reach"):
        sinusoid_arm_trajectory(kin, np.asarray(RobotConfig().home_arm_deg, float), 170.0, 0.04, 30, iterations=5)


def test_response_recovers_gain_and_lag():
    f, t = 0.04, np.arange(200)
    target = np.stack([np.sin(2 * np.pi * f * t), np.zeros_like(t, float)], 1)
    eye = np.stack([0.5 * np.sin(2 * np.pi * f * (t - 2)), np.zeros_like(t, float)], 1)  # half, 2 samples late
    r = response(target, eye, f)
    assert r["gain"] == pytest.approx(0.5, rel=1e-9)
    assert r["phase_deg"] == pytest.approx(-360 * f * 2, abs=1e-6)


def test_on_hand_fraction_counts_nan_as_off():
    gaze = np.array([[0.0, 0.0], [0.03, 0.0], [0.05, 0.0], [np.nan, np.nan]])
    assert on_hand_fraction(gaze, 0.04) == 0.5


def test_the_wrist_defaults_to_the_configured_pose(kin):
    arm = np.asarray(RobotConfig().home_arm_deg, float)[None]
    fixed = kin.palm_center(arm)
    np.testing.assert_allclose(kin.palm_center(arm, np.asarray(RobotConfig().wrist_deg)), fixed, atol=1e-12)
    assert np.linalg.norm(kin.palm_center(arm, np.array([0.0, 0.0, 20.0])) - fixed) > 1e-3
