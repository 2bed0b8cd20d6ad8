"""NumPy forward kinematics against pybullet and docs/world.md §1.3, §2; projection and gaze angles."""

from __future__ import annotations

import numpy as np

from pursuit.world.kinematics import project


def test_eye_at_zero_matches_simulator_notes(kin):
    tf = kin.eye_pose(np.zeros((1, 2)))[0]
    np.testing.assert_allclose(tf[:3, 3], [-0.0564, 0.034, 0.3469], atol=2e-4)
    np.testing.assert_allclose(tf[:3, 2], [-1, 0, 0], atol=1e-5)  # looks forward (-x)
    np.testing.assert_allclose(tf[:3, 0], [0, 1, 0], atol=1e-5)  # image right = robot's right
    np.testing.assert_allclose(tf[:3, 1], [0, 0, -1], atol=1e-5)  # image down = down


def test_eye_signs(kin):
    right, up = kin.eye_pose(np.array([[10.0, 0.0], [0.0, 10.0]]))[:, :3, 2]
    assert right[1] > 0.15 and up[2] > 0.15
    np.testing.assert_allclose(kin.eye_pose(np.zeros((1, 2)))[0, :3, 3], kin.eye_pose([[20.0, -15.0]])[0, :3, 3],
                               atol=1e-12)  # the eye turns about its own centre


def test_fk_matches_pybullet(kin, pb, robot, pose):
    rng = np.random.default_rng(0)
    arms = np.array(robot.cfg.home_arm_deg) + rng.uniform(-30, 30, (5, 4))
    eyes = rng.uniform(-40, 40, (5, 2))
    hands, cams = kin.hand_pose(arms), kin.eye_pose(eyes)
    for arm, eye, hand, cam in zip(arms, eyes, hands, cams):
        pose(pb, arm, eye)
        np.testing.assert_allclose(pb.link_pose("r_hand"), hand, atol=1e-6)
        np.testing.assert_allclose(pb.link_pose("r_eye"), cam, atol=1e-6)


def test_gaze_angles_put_the_point_on_the_optical_axis(kin):
    rng = np.random.default_rng(1)
    eyes = rng.uniform(-40, 40, (6, 2))
    cams = kin.eye_pose(eyes)
    points = cams[:, :3, 3] + rng.uniform(0.1, 1.0, (6, 1)) * cams[:, :3, 2]
    np.testing.assert_allclose(kin.gaze_angles_to_point(points), eyes, atol=1e-6)
    uv = project(kin.eye_pose(kin.gaze_angles_to_point(points)), points, 285.6, 320, 240)
    np.testing.assert_allclose(uv, np.tile([159.5, 119.5], (6, 1)), atol=1e-6)


def test_palm_point_is_fixated_at_home(kin, robot):
    palm = kin.palm_center(np.array([robot.cfg.home_arm_deg]))
    gaze = kin.gaze_angles_to_point(palm)
    assert np.all(np.abs(gaze) < 1.0)  # the home gaze (0, 0) already passes through the palm point
    dist = np.linalg.norm(palm - kin.eye_pose(np.zeros((1, 2)))[:, :3, 3])
    assert 0.08 < dist < 0.2


def test_project_batched_points(kin):
    cams = kin.eye_pose(np.zeros((2, 2)))
    pts = cams[:, None, :3, 3] + np.array([[[0, 0.01, 0], [-0.5, 0, 0]], [[0.5, 0, 0], [-0.5, 0, 0.05]]])
    uv = project(cams, pts, 100.0, 64, 48)
    assert uv.shape == (2, 2, 2)
    assert np.isnan(uv[0, 0]).all() and np.isnan(uv[1, 0]).all()  # beside and behind the eye
    np.testing.assert_allclose(uv[1, 1], [31.5, 23.5 - 100 * 0.05 / 0.5], atol=1e-3)  # URDF rpy are rounded


def test_mujoco_eye_camera_matches_kinematics(kin, mj, pose):
    for eye in ([0.0, 0.0], [25.0, -12.0], [-30.0, 20.0]):
        pose(mj, (-80.0, 25.0, 35.0, 85.0), eye)
        np.testing.assert_allclose(mj.camera_pose(), kin.eye_pose([eye])[0], atol=1e-6)
