"""World layer, kinematics: batched NumPy forward kinematics of the built iCub URDF (hand and eye camera poses),
pinhole projection and the eye angles that fixate a world point.

Frames: the world is the iCub root frame (x backward, y right, z up). The camera frame is the ``r_eye`` link:
z is the optical axis, x is image right, y is image down. Angles in the public API are degrees; eye angles are
ordered [pan, tilt], with +pan looking to the robot's right (image right) and +tilt looking up.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pursuit.world.robot import ARM_JOINTS, EYE_JOINTS, EYE_LINK, HAND_LINK, WRIST_JOINTS, RobotModel


@dataclass(frozen=True)
class Joint:
    """One URDF joint: fixed transform to the parent, then a rotation about ``axis`` (revolute) or none."""

    name: str
    parent: str
    child: str
    origin: np.ndarray  # (4,4) parent -> joint frame
    axis: np.ndarray  # (3,) unit axis in the joint frame
    revolute: bool


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (rad, (...,3)) to rotation matrices (...,3,3): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = np.moveaxis(np.asarray(rpy, np.float64), -1, 0)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rows = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return np.stack([np.stack(row, -1) for row in rows], -2)


def _segments(chain: list[Joint], moving: frozenset[str]):
    """A chain as fixed transforms between its moving joints (the revolute joints named in ``moving``; the others
    stay at 0): prefixes (4,4) each ending at a moving joint's frame, their names, the axes' skew matrices and
    their squares (J,3,3), and the fixed tail after the last one. tf = Π_i (prefix_i · R_i) · tail."""
    prefixes, names, axes = [], [], []
    acc = np.eye(4)
    for j in chain:
        acc = acc @ j.origin
        if j.revolute and j.name in moving:
            prefixes.append(acc)
            names.append(j.name)
            axes.append(j.axis)
            acc = np.eye(4)
    skew = np.array([[[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]] for a in axes], np.float64).reshape(-1, 3, 3)
    return prefixes, names, skew, skew @ skew, acc


def _floats(text: str | None, default: str) -> np.ndarray:
    return np.array([float(x) for x in (text or default).split()], np.float64)


def parse_joints(urdf_path: str | Path) -> dict[str, Joint]:
    """All joints of a URDF, keyed by child link name."""
    joints = {}
    for j in ET.parse(urdf_path).getroot().findall("joint"):
        origin = j.find("origin")
        tf = np.eye(4)
        tf[:3, :3] = rpy_matrix(_floats(None if origin is None else origin.get("rpy"), "0 0 0"))
        tf[:3, 3] = _floats(None if origin is None else origin.get("xyz"), "0 0 0")
        axis_el = j.find("axis")
        axis = _floats(None if axis_el is None else axis_el.get("xyz"), "1 0 0")
        child = j.find("child").get("link")
        joints[child] = Joint(j.get("name"), j.find("parent").get("link"), child, tf,
                              axis / np.linalg.norm(axis), j.get("type") in ("revolute", "continuous"))
    return joints


class Kinematics:
    """Forward kinematics of the right hand and right eye; all other joints (torso, neck) are held at 0.

    Args:
        model: the built robot model (its URDF is parsed once here).
    """

    def __init__(self, model: RobotModel):
        self.model = model
        joints = parse_joints(model.urdf_path)
        self._hand_chain = self._chain(joints, HAND_LINK)
        self._eye_chain = self._chain(joints, EYE_LINK)
        self._wrist_rad = dict(zip(WRIST_JOINTS, np.radians(model.cfg.wrist_deg)))
        self.palm_point = np.asarray(model.cfg.palm_point_m, np.float64)
        # the last pose of each chain and the joint values it came from: a world step asks for the same hand and
        # eye poses several times (moving the arm, rendering, the gaze on the palm), at 0.2-0.5 ms each
        self._last: dict[str, tuple[bytes, np.ndarray]] = {}
        self._segments: dict[tuple, tuple] = {}  # the fixed parts of each chain (see _fk)

    def _cached(self, chain: str, joint_values: tuple, compute) -> np.ndarray:
        """``compute()``, or a copy of the last result of ``chain`` when its ``joint_values`` (arrays or None) are
        the same, shape and bits."""
        key = b"|".join(b"-" if a is None else str(a.shape).encode() + a.tobytes() for a in joint_values)
        last = self._last.get(chain)
        if last is None or last[0] != key:
            last = self._last[chain] = (key, compute())
        return last[1].copy()

    @staticmethod
    def _chain(joints: dict[str, Joint], link: str) -> list[Joint]:
        chain = []
        while link in joints:
            chain.append(joints[link])
            link = joints[link].parent
        return chain[::-1]

    def _fk(self, chain: list[Joint], q: dict[str, np.ndarray], batch: int) -> np.ndarray:
        """Pose (B,4,4) of the chain's last link; ``q`` maps joint names to (B,) rad (missing joints are 0).

        The fixed transforms between the moving joints are multiplied once per chain and set of moving joints
        (:func:`_segments`), and the joints' rotations come from one Rodrigues evaluation: 2 small products per
        moving joint instead of one per joint plus a rotation matrix each (docs/speed.md, "The non-GEMM work of a
        training iteration")."""
        key = (id(chain), frozenset(q))  # the chains are this object's own lists
        if key not in self._segments:
            self._segments[key] = _segments(chain, key[1])
        prefixes, names, skew, skew_sq, tail = self._segments[key]
        if not names:
            return np.tile(tail, (batch, 1, 1))
        angle = np.stack([np.broadcast_to(np.asarray(q[n], np.float64), (batch,)) for n in names], -1)  # (B,J)
        s, c = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
        rot = np.eye(3) + s * skew + (1 - c) * skew_sq  # (B,J,3,3), Rodrigues
        tf = np.tile(np.eye(4), (batch, 1, 1))
        for i, prefix in enumerate(prefixes):
            tf = tf @ prefix
            tf[:, :3, :3] = tf[:, :3, :3] @ rot[:, i]  # a rotation has no translation: only the 3 x 3 block moves
        return tf @ tail

    def hand_pose(self, arm_deg: np.ndarray, wrist_deg: np.ndarray | None = None, slot: str = "hand") -> np.ndarray:
        """World pose of ``r_hand``.

        Args:
            arm_deg: (B,4) shoulder pitch, roll, yaw, elbow in deg.
            wrist_deg: (B,3) or (3,) prosup, pitch, yaw in deg; None: the config's fixed wrist.
            slot: which last pose to reuse and keep: a pose of another arm than the robot's own (the plane's
                virtual palm) takes its own slot, so that it does not evict the real hand's.

        Returns:
            (B,4,4) float64 homogeneous transforms r_hand -> world (m).
        """
        arm_deg = np.atleast_2d(np.asarray(arm_deg, np.float64))
        wrist = None if wrist_deg is None else np.asarray(wrist_deg, np.float64)

        def compute() -> np.ndarray:
            arm = np.radians(arm_deg)
            q = {name: arm[:, i] for i, name in enumerate(ARM_JOINTS)}
            if wrist is None:
                q.update({k: np.full(len(arm), v) for k, v in self._wrist_rad.items()})
            else:
                w = np.broadcast_to(np.radians(wrist), (len(arm), 3))
                q.update({name: w[:, i] for i, name in enumerate(WRIST_JOINTS)})
            return self._fk(self._hand_chain, q, len(arm))

        return self._cached(slot, (arm_deg, wrist), compute)

    def palm_center(self, arm_deg: np.ndarray, wrist_deg: np.ndarray | None = None, slot: str = "hand") -> np.ndarray:
        """World position (B,3) in m of the configured palm point (``RobotConfig.palm_point_m`` in r_hand)."""
        tf = self.hand_pose(arm_deg, wrist_deg, slot)
        return tf[:, :3, :3] @ self.palm_point + tf[:, :3, 3]

    def eye_pose(self, eye_deg: np.ndarray) -> np.ndarray:
        """Camera-to-world pose of the right eye.

        Args:
            eye_deg: (B,2) [pan, tilt] in deg (+pan = image right, +tilt = up).

        Returns:
            (B,4,4) float64; columns 0, 1, 2 of the rotation are image right, image down and the optical axis.
        """
        eye = np.radians(np.atleast_2d(np.asarray(eye_deg, np.float64)))
        # The URDF's joint values already follow our signs: +r_eye_pan_joint looks right, +eyes_tilt looks up.
        q = {EYE_JOINTS[0]: eye[:, 0], EYE_JOINTS[1]: eye[:, 1]}
        return self._cached("eye", (eye,), lambda: self._fk(self._eye_chain, q, len(eye)))

    def gaze_angles_to_point(self, point_world: np.ndarray) -> np.ndarray:
        """Eye angles [pan, tilt] (B,2) in deg that put ``point_world`` (B,3, m) on the optical axis.

        Closed form: the eye turns about its own centre, tilt (outer joint) about the zero-pose camera x axis and
        pan (inner) about the tilted camera y axis, so the optical axis is (sin p, -cos p sin t, cos p cos t) in
        the zero-pose camera frame (checked against the numerical solution in the tests).
        """
        point = np.atleast_2d(np.asarray(point_world, np.float64))

        def compute() -> np.ndarray:
            zero = self._zero_eye
            d = np.einsum("ji,bj->bi", zero[:3, :3], point - zero[:3, 3])
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            pan = np.arcsin(np.clip(d[:, 0], -1.0, 1.0))
            tilt = np.arctan2(-d[:, 1], d[:, 2])
            return np.degrees(np.stack([pan, tilt], axis=-1))

        # a world step asks for the same target's angles twice (before the arm moves, and as the last step's target)
        return self._cached("gaze angles", (point,), compute)

    @property
    def eye_centre(self) -> np.ndarray:
        """(3,) world position of the eye's centre (m): the camera's origin, which the eye turns about."""
        return self._zero_eye[:3, 3].copy()

    @property
    def _zero_eye(self) -> np.ndarray:
        if not hasattr(self, "_zero_eye_pose"):
            self._zero_eye_pose = self.eye_pose(np.zeros((1, 2)))[0]
        return self._zero_eye_pose

    def gaze_residual(self, ang: np.ndarray, point: np.ndarray) -> np.ndarray:
        """Normalised image coordinates (x/z, y/z) (B,2) of ``point`` for eye angles ``ang`` (deg); 0 on the axis."""
        cam = world_to_camera(self.eye_pose(ang), point)
        return cam[:, :2] / cam[:, 2:3]


def world_to_camera(eye_pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (B,3) or (B,N,3) in world coordinates to the camera frame, same shape (m)."""
    rot, pos = eye_pose[:, :3, :3], eye_pose[:, :3, 3]
    pts = np.asarray(points, np.float64)
    if pts.ndim == 2:
        return np.einsum("bji,bj->bi", rot, pts - pos)
    return np.einsum("bji,bnj->bni", rot, pts - pos[:, None])


def project(eye_pose: np.ndarray, points: np.ndarray, focal_px: float, width: int, height: int) -> np.ndarray:
    """Pinhole projection of world points to pixel coordinates.

    Args:
        eye_pose: (B,4,4) camera-to-world poses.
        points: (B,3) or (B,N,3) world points in m.
        focal_px: focal length in pixels.
        width, height: image size in pixels.

    Returns:
        (B,2) or (B,N,2) float64 (u, v): u grows to the right, v downwards; pixel (i, j) has its centre at
        u = j, v = i, so the image centre is ((width-1)/2, (height-1)/2). Points behind the eye give NaN.
    """
    cam = world_to_camera(eye_pose, points)
    z = np.where(cam[..., 2] > 1e-6, cam[..., 2], np.nan)  # at or behind the eye: no projection
    u = (width - 1) / 2 + focal_px * cam[..., 0] / z
    v = (height - 1) / 2 + focal_px * cam[..., 1] / z
    return np.stack([u, v], -1)


__all__ = [
    "Joint",
    "Kinematics",
    "parse_joints",
    "project",
    "rpy_matrix",
    "world_to_camera",
]
