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


def test_a_repeated_pose_is_served_from_the_last_one_and_equals_a_fresh_computation(kin):
    """A world step asks for the same hand and eye poses several times; the last one is reused, bit for bit."""
    fresh = Kinematics(kin.model)
    arms = [np.array([[-30.0, 30.0, 0.0, 45.0]]), np.array([[-31.0, 30.0, 0.0, 45.0]])]
    wrists = [None, np.array([10.0, -5.0, 3.0]), np.array([[10.0, -5.0, 3.0]])]
    for arm in [*arms, arms[0]]:
        for wrist in wrists:
            first = kin.hand_pose(arm, wrist)
            first[:] = 0.0  # a caller that writes into its pose does not change the next caller's
            again = kin.hand_pose(arm, wrist)
            fresh._last.clear()
            assert np.array_equal(again, fresh.hand_pose(arm, wrist))
    eye_a, eye_b = np.array([[3.0, -2.0]]), np.array([[3.0, -2.5]])
    for eye in (eye_a, eye_b, eye_a, np.r_[eye_a, eye_b]):
        fresh._last.clear()
        assert np.array_equal(kin.eye_pose(eye), fresh.eye_pose(eye))
    assert not np.array_equal(kin.hand_pose(arms[0]), kin.hand_pose(arms[1]))


def _axis_angle_matrix(axis, angle):
    """Rotations (B,4,4) about the unit ``axis`` (3,) by ``angle`` (B,) rad (Rodrigues), one joint at a time."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    out = np.tile(np.eye(4), (len(angle), 1, 1))
    out[:, :3, :3] = np.eye(3) + s * k + (1 - c) * (k @ k)
    return out


def _chain_as_first_written(chain, q, batch):
    """The forward kinematics joint by joint, a 4 x 4 rotation matrix per moving joint (the form it replaced)."""
    tf = np.tile(np.eye(4), (batch, 1, 1))
    for j in chain:
        tf = tf @ j.origin
        if j.revolute and j.name in q:
            tf = tf @ _axis_angle_matrix(j.axis, np.broadcast_to(np.asarray(q[j.name], np.float64), (batch,)))
    return tf


def test_the_precomposed_chains_equal_the_joint_by_joint_product(kin):
    """Fixed transforms multiplied once and one Rodrigues evaluation (docs/speed.md): the same poses to float64
    round-off, for the hand (arm and wrist moving, the torso at 0) and the eye, one pose or several."""
    from pursuit.world.robot import ARM_JOINTS, EYE_JOINTS, WRIST_JOINTS

    rng = np.random.default_rng(3)
    for batch in (1, 4):
        arm = {n: rng.uniform(-1.5, 1.5, batch) for n in (*ARM_JOINTS, *WRIST_JOINTS)}
        eye = {n: rng.uniform(-0.6, 0.6, batch) for n in EYE_JOINTS}
        for chain, q in ((kin._hand_chain, arm), (kin._eye_chain, eye), (kin._eye_chain, {})):
            assert np.allclose(kin._fk(chain, q, batch), _chain_as_first_written(chain, q, batch), rtol=0, atol=1e-14)
