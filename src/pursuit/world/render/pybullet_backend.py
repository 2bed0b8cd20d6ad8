"""World layer, rendering: the pybullet backend (DIRECT client, CPU TinyRenderer, kinematics only).

One physics client per renderer. Joints are set with ``resetJointState`` (never ``stepSimulation``, docs/world.md
§5.2). The plane is a textured ``GEOM_MESH`` quad with explicit UVs, wound counter-clockwise as the robot sees it
because TinyRenderer culls back faces (docs/world.md §5.2).
"""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path

import numpy as np
import pybullet as p
from PIL import Image

from pursuit.world.render.base import RenderConfig, SceneRenderer, plane_rotation
from pursuit.world.robot import ARM_JOINTS, EYE_JOINTS, WRIST_JOINTS, RobotModel


def _quat_xyzw(rot: np.ndarray) -> list[float]:
    """Rotation matrix (3,3) to a pybullet quaternion [x, y, z, w]."""
    w = np.sqrt(max(1e-12, 1.0 + np.trace(rot))) / 2
    if w > 1e-3:
        x = (rot[2, 1] - rot[1, 2]) / (4 * w)
        y = (rot[0, 2] - rot[2, 0]) / (4 * w)
        z = (rot[1, 0] - rot[0, 1]) / (4 * w)
        return [x, y, z, w]
    # Near 180 degrees the trace formula is ill-conditioned; use the largest diagonal element instead.
    i = int(np.argmax(np.diag(rot)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = np.sqrt(max(1e-12, 1.0 + rot[i, i] - rot[j, j] - rot[k, k])) * 2
    q = np.zeros(4)
    q[i], q[j], q[k], q[3] = s / 4, (rot[j, i] + rot[i, j]) / s, (rot[k, i] + rot[i, k]) / s, (rot[k, j] - rot[j, k]) / s
    return list(q)


class PybulletRenderer(SceneRenderer):
    """TinyRenderer eye renderer; see :class:`pursuit.world.render.base.Renderer` for the methods.

    Args:
        cfg: camera and lighting.
        robot: the built robot model.
    """

    def __init__(self, cfg: RenderConfig, robot: RobotModel):
        if cfg.hand_texture != "none":  # backend "auto" fell back to pybullet
            from pursuit.config import ConfigError

            raise ConfigError(f"render.hand_texture = {cfg.hand_texture!r} needs the MuJoCo backend, which cannot "
                              "render here (see `pursuit render --json`); use hand_texture = none")
        super().__init__(cfg, robot)
        self.client = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(robot.urdf_path), useFixedBase=True, physicsClientId=self.client)
        n = p.getNumJoints(self.body, physicsClientId=self.client)
        info = [p.getJointInfo(self.body, i, physicsClientId=self.client) for i in range(n)]
        self.joint_index = {row[1].decode(): i for i, row in enumerate(info)}
        self.link_index = {row[12].decode(): i for i, row in enumerate(info)}
        self._set_joints(dict(zip(WRIST_JOINTS, robot.cfg.wrist_deg)))
        self._tex_dir = tempfile.TemporaryDirectory(prefix="pursuit-tex-")
        self._textures: dict[str, int] = {}
        self._texture_id = -1
        self.plane, self._plane_size = -1, None
        self._apply_arm()
        self.set_plane(*self.DEFAULT_PLANE)
        self.set_texture(np.full((8, 8), 0.5, np.float32))

    def _set_joints(self, deg: dict[str, float]) -> None:
        for name, value in deg.items():
            p.resetJointState(self.body, self.joint_index[name], np.radians(value), physicsClientId=self.client)

    def _apply_arm(self) -> None:
        self._set_joints(dict(zip(ARM_JOINTS, self.arm_deg)))

    def _apply_wrist(self, wrist_deg: np.ndarray) -> None:
        self._set_joints(dict(zip(WRIST_JOINTS, wrist_deg)))

    def _apply_eye(self) -> None:
        # The camera pose comes from our kinematics; the joints are set only so getLinkState agrees with it.
        self._set_joints(dict(zip(EYE_JOINTS, self.eye_deg)))

    def set_plane(self, center_world: np.ndarray, normal: np.ndarray, size_m: np.ndarray) -> None:
        """See :meth:`Renderer.set_plane`. A new size rebuilds the quad (rare); a new pose only moves it (us)."""
        size = tuple(float(s) for s in np.asarray(size_m).reshape(2))
        if size != self._plane_size:
            self._make_plane(size)
        quat = _quat_xyzw(plane_rotation(normal))
        pos = [float(c) for c in np.asarray(center_world).reshape(3)]
        p.resetBasePositionAndOrientation(self.plane, pos, quat, physicsClientId=self.client)

    def _make_plane(self, size: tuple[float, float]) -> None:
        if self.plane >= 0:
            p.removeBody(self.plane, physicsClientId=self.client)
        hw, hh = size[0] / 2, size[1] / 2
        # Local frame: x = normal (towards the robot), y = right, z = up as the robot sees it.
        verts = [[0, -hw, -hh], [0, hw, -hh], [0, hw, hh], [0, -hw, hh]]
        shape = p.createVisualShape(p.GEOM_MESH, vertices=verts, indices=[0, 1, 2, 0, 2, 3],
                                    uvs=[[0, 0], [1, 0], [1, 1], [0, 1]], normals=[[1, 0, 0]] * 4,
                                    physicsClientId=self.client)
        self.plane = p.createMultiBody(0, -1, shape, physicsClientId=self.client)
        self._plane_size = size
        if self._texture_id >= 0:
            p.changeVisualShape(self.plane, -1, textureUniqueId=self._texture_id, rgbaColor=[1, 1, 1, 1],
                                physicsClientId=self.client)

    def set_texture(self, image: np.ndarray) -> None:
        """See :meth:`Renderer.set_texture`. Each distinct image is uploaded once and then reused by id."""
        img = np.ascontiguousarray(np.clip(np.asarray(image, np.float32), 0, 1) * 255 + 0.5).astype(np.uint8)
        key = hashlib.sha1(img.tobytes() + str(img.shape).encode()).hexdigest()
        if key not in self._textures:
            path = Path(self._tex_dir.name) / f"{key}.png"
            Image.fromarray(img, "L").convert("RGB").save(path, compress_level=0)  # zlib dominated the upload
            self._textures[key] = p.loadTexture(str(path), physicsClientId=self.client)
        self._texture_id = self._textures[key]
        p.changeVisualShape(self.plane, -1, textureUniqueId=self._texture_id, rgbaColor=[1, 1, 1, 1],
                            physicsClientId=self.client)

    def _camera(self, cam_pose: np.ndarray, fovy: float, width: int, height: int, **kw) -> tuple:
        pos, rot = cam_pose[:3, 3], cam_pose[:3, :3]
        view = p.computeViewMatrix(pos, pos + rot[:, 2], -rot[:, 1], physicsClientId=self.client)
        proj = p.computeProjectionMatrixFOV(fovy, width / height, self.cfg.near_m, self.cfg.far_m,
                                            physicsClientId=self.client)
        c = self.cfg
        return p.getCameraImage(width, height, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0,
                                lightDirection=list(c.light_direction), lightAmbientCoeff=c.ambient,
                                lightDiffuseCoeff=c.diffuse, lightSpecularCoeff=c.specular,
                                physicsClientId=self.client, **kw)

    def _render(self, cam_pose: np.ndarray, fovy: float, width: int, height: int) -> np.ndarray:
        img = self._camera(cam_pose, fovy, width, height, flags=p.ER_NO_SEGMENTATION_MASK)[2]
        return np.reshape(np.asarray(img, np.uint8), (height, width, 4))[..., :3].copy()

    def _render_mask(self, cam_pose: np.ndarray, fovy: float, width: int, height: int) -> np.ndarray:
        seg = self._camera(cam_pose, fovy, width, height)[4]
        return np.reshape(np.asarray(seg), (height, width)) == self.body

    def link_pose(self, link: str) -> np.ndarray:
        """pybullet's own world pose (4,4) of ``link`` (for cross-checking our kinematics)."""
        state = p.getLinkState(self.body, self.link_index[link], computeForwardKinematics=1,
                               physicsClientId=self.client)
        pose = np.eye(4)
        pose[:3, :3] = np.reshape(p.getMatrixFromQuaternion(state[5]), (3, 3))
        pose[:3, 3] = state[4]
        return pose

    def close(self) -> None:
        if self.client >= 0:
            p.disconnect(physicsClientId=self.client)
            self.client = -1
            self._tex_dir.cleanup()


__all__ = ["PybulletRenderer"]
