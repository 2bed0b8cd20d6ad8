"""Closed-form gaze angles put the point on the optical axis."""

import numpy as np

from pursuit.world.kinematics import Kinematics
from pursuit.world.robot import RobotConfig, build_robot_model


def test_gaze_angles_put_points_on_the_optical_axis():
    kin = Kinematics(build_robot_model(RobotConfig()))
    rng = np.random.default_rng(0)
    eye = kin.eye_pose(np.zeros((1, 2)))[0]
    # points 0.1-1 m away within +-45 deg pan and +-35 deg tilt of straight ahead
    pan, tilt = np.radians(rng.uniform(-45, 45, 200)), np.radians(rng.uniform(-35, 35, 200))
    dist = rng.uniform(0.1, 1.0, 200)
    d_cam = np.stack([np.sin(pan), -np.cos(pan) * np.sin(tilt), np.cos(pan) * np.cos(tilt)], -1)
    points = eye[:3, 3] + (d_cam * dist[:, None]) @ eye[:3, :3].T
    ang = kin.gaze_angles_to_point(points)
    assert np.abs(kin.gaze_residual(ang, points)).max() < 1e-9
    assert np.allclose(ang, np.degrees(np.stack([pan, tilt], -1)))
    cam = np.einsum("bji,bj->bi", kin.eye_pose(ang)[:, :3, :3], points - kin.eye_pose(ang)[:, :3, 3])
    assert (cam[:, 2] > 0).all()  # in front of the eye, not behind it
