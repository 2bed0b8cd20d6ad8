"""World layer, rendering: the ``Renderer`` protocol, its config, and the backend-independent scene logic
(eye camera from our kinematics, plane pose, window/full/third-person cameras) shared by the pybullet and MuJoCo
backends. ``make_renderer`` picks a backend.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from pursuit.config import Validated, param
from pursuit.world.kinematics import Kinematics
from pursuit.world.robot import RobotModel

log = logging.getLogger(__name__)

GREY_WEIGHTS = np.array([0.299, 0.587, 0.114], np.float32)  # ITU-R 601 luma, so the grey plane keeps its values


@dataclass(frozen=True, kw_only=True)
class RenderConfig(Validated):
    """Camera and lighting of the eye renderer (lighting: docs/world.md §5.4)."""

    backend: Literal["auto", "pybullet", "mujoco"] = param("auto", doc="auto = MuJoCo if a GL context works")
    focal_px: float = param(285.6, low=10.0, high=5000.0, doc="focal length, px (paper's 11/22 deg windows)")
    window_px: int = param(110, low=8, high=1024, doc="side of the centre window that is rendered each step")
    full_width_px: int = param(320, low=8, high=4096, doc="full eye image width")
    full_height_px: int = param(240, low=8, high=4096, doc="full eye image height")
    near_m: float = param(0.04, low=0.001, high=1.0, doc="near plane (>= 0.035 clears the eye meshes)")
    far_m: float = param(5.0, low=0.1, high=100.0, doc="far plane")
    light_direction: tuple[float, float, float] = param((1.0, 0.0, 0.3), doc="direction towards the light (world)")
    ambient: float = param(0.6, low=0.0, high=1.0, doc="ambient light coefficient")
    diffuse: float = param(0.4, low=0.0, high=1.0, doc="diffuse light coefficient")
    specular: float = param(0.0, low=0.0, high=1.0, doc="specular light coefficient")
    third_person_px: tuple[int, int] = param((480, 360), low=16, high=4096, doc="third-person image (width, height)")
    third_person_eye_m: tuple[float, float, float] = param((0.25, 0.85, 0.75), doc="third-person camera position (world, m)")
    third_person_target_m: tuple[float, float, float] = param((-0.35, 0.05, 0.3), doc="third-person look-at point (world, m)")
    third_person_fovy_deg: float = param(60.0, low=1.0, high=170.0, doc="third-person vertical field of view")
    hand_texture: Literal["none", "dead_leaves"] = param(
        "none", doc="none = the official uniform hand; dead_leaves = a skin-like texture on the hand (MuJoCo only)")
    hand_texture_radii_mm: tuple[float, float] = param(
        (0.6, 6.0), low=0.05, high=50.0, doc="smallest and largest disk radius of the hand's texture, mm")

    def _check(self) -> None:
        from pursuit.config import ConfigError

        if self.far_m <= self.near_m:
            raise ConfigError(f"far_m = {self.far_m} must exceed near_m = {self.near_m}")
        if self.hand_texture_radii_mm[0] >= self.hand_texture_radii_mm[1]:
            raise ConfigError(f"hand_texture_radii_mm = {self.hand_texture_radii_mm}: the first (smallest) radius "
                              "must be below the second")
        if self.hand_texture != "none" and self.backend == "pybullet":
            raise ConfigError(f"hand_texture = {self.hand_texture!r} needs the MuJoCo backend (the hand's STL meshes "
                              "have no texture coordinates that pybullet could use); set render.backend to mujoco")


class Renderer(Protocol):
    """An eye renderer for one scene: the iCub right arm and a textured plane, seen by the right eye."""

    def set_arm(self, arm_deg: np.ndarray) -> None:
        """Arm joints (4,) deg: shoulder pitch, roll, yaw, elbow (the wrist stays at the config's value)."""

    def set_wrist(self, wrist_deg: np.ndarray) -> None:
        """Wrist joints (3,) deg: prosup, pitch, yaw (appearance tests; training keeps the config's wrist)."""

    def set_eye(self, eye_deg: np.ndarray) -> None:
        """Eye angles (2,) deg [pan, tilt]."""

    def set_plane(self, center_world: np.ndarray, normal: np.ndarray, size_m: np.ndarray) -> None:
        """Plane centre (3,) m, unit normal (3,) pointing at the robot, size (2,) (width, height) m."""

    def set_texture(self, image: np.ndarray) -> None:
        """Grey texture (H,W) float32 in [0,1]; row 0 is the top, column 0 the left as the robot sees it."""

    def render_window(self) -> np.ndarray:
        """Centre window (window_px, window_px) float32 grey in [0,1]."""

    def render_full(self) -> np.ndarray:
        """Full eye image (full_height_px, full_width_px, 3) uint8."""

    def render_third_person(self) -> np.ndarray:
        """Third-person view (H,W,3) uint8."""

    def hand_mask_window(self) -> np.ndarray:
        """Robot pixels of the centre window, (window_px, window_px) bool."""

    def close(self) -> None:
        """Free the backend's resources."""


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """Camera-to-world pose (4,4) in our camera convention (z optical, x right, y down)."""
    z = np.asarray(target, np.float64) - np.asarray(eye, np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    pose[:3, 3] = eye
    return pose


def plane_rotation(normal: np.ndarray) -> np.ndarray:
    """Rotation (3,3) whose columns are the plane normal, its rightward and its upward in-plane axes.

    "Rightward" is to the right as seen from the robot, looking against the normal; "upward" is as close to world
    +z as the plane allows (world +y is used instead for a horizontal plane).
    """
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    up = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    right = np.cross(up, n)
    right /= np.linalg.norm(right)
    return np.stack([n, right, np.cross(n, right)], 1)


def fovy_deg(height_px: int, focal_px: float) -> float:
    """Vertical field of view (deg) of an image ``height_px`` tall with focal length ``focal_px``."""
    return float(np.degrees(2 * np.arctan(height_px / 2 / focal_px)))


def to_grey(rgb: np.ndarray) -> np.ndarray:
    """(H,W,3) uint8 to (H,W) float32 in [0,1]."""
    return (rgb.astype(np.float32) @ GREY_WEIGHTS) / 255.0


class SceneRenderer:
    """Shared state and camera logic; a backend implements ``_render`` and ``_render_mask`` and the setters' hooks.

    Args:
        cfg: camera and lighting.
        robot: the built robot model.
    """

    DEFAULT_PLANE = (np.array([-0.6, 0.034, 0.347]), np.array([1.0, 0.0, 0.0]), np.array([2.0, 1.33]))

    def __init__(self, cfg: RenderConfig, robot: RobotModel):
        self.cfg, self.robot = cfg, robot
        self.kin = Kinematics(robot)
        self.arm_deg = np.asarray(robot.cfg.home_arm_deg, np.float64)
        self.eye_deg = np.zeros(2)
        self.wrist_deg = np.asarray(robot.cfg.wrist_deg, np.float64)
        self.eye_pose = self.kin.eye_pose(self.eye_deg[None])[0]

    def set_wrist(self, wrist_deg: np.ndarray) -> None:
        """Wrist joints (3,) deg: prosup, pitch, yaw (changes the hand's appearance; tests only)."""
        self.wrist_deg = np.asarray(wrist_deg, np.float64).reshape(3)
        self._apply_wrist(self.wrist_deg)

    def set_eye(self, eye_deg: np.ndarray) -> None:
        """Eye angles (2,) deg [pan, tilt]; the camera pose comes from our kinematics."""
        self.eye_deg = np.asarray(eye_deg, np.float64).reshape(2)
        self.eye_pose = self.kin.eye_pose(self.eye_deg[None])[0]
        self._apply_eye()

    def set_arm(self, arm_deg: np.ndarray) -> None:
        """Arm joints (4,) deg: shoulder pitch, roll, yaw, elbow."""
        self.arm_deg = np.asarray(arm_deg, np.float64).reshape(4)
        self._apply_arm()

    def render_window(self) -> np.ndarray:
        """Centre window (window_px, window_px) float32 grey in [0,1], rendered alone (fovy = 2 atan(w/2/f))."""
        w = self.cfg.window_px
        return to_grey(self._render(self.eye_pose, fovy_deg(w, self.cfg.focal_px), w, w))

    def render_full(self) -> np.ndarray:
        """Full eye image (full_height_px, full_width_px, 3) uint8."""
        h = self.cfg.full_height_px
        return self._render(self.eye_pose, fovy_deg(h, self.cfg.focal_px), self.cfg.full_width_px, h)

    def render_third_person(self) -> np.ndarray:
        """View (H,W,3) uint8 from ``cfg.third_person_eye_m`` towards ``cfg.third_person_target_m``."""
        c = self.cfg
        pose = look_at(np.array(c.third_person_eye_m), np.array(c.third_person_target_m))
        return self._render(pose, c.third_person_fovy_deg, *c.third_person_px)

    def hand_mask_window(self) -> np.ndarray:
        """Robot pixels of the centre window, (window_px, window_px) bool (a separate segmentation render)."""
        w = self.cfg.window_px
        return self._render_mask(self.eye_pose, fovy_deg(w, self.cfg.focal_px), w, w)

    # Backend hooks -------------------------------------------------------------------------------------------
    def _apply_eye(self) -> None:
        """Push ``self.eye_deg`` into the backend (optional: the camera pose is passed to ``_render``)."""

    def _apply_arm(self) -> None:
        raise NotImplementedError

    def _apply_wrist(self, wrist_deg: np.ndarray) -> None:
        raise NotImplementedError

    def _render(self, cam_pose: np.ndarray, fovy: float, width: int, height: int) -> np.ndarray:
        """RGB (height,width,3) uint8 seen from ``cam_pose`` (4,4; z optical, x right, y down)."""
        raise NotImplementedError

    def _render_mask(self, cam_pose: np.ndarray, fovy: float, width: int, height: int) -> np.ndarray:
        """Robot pixels (height,width) bool."""
        raise NotImplementedError


__all__ = ["RenderConfig", "Renderer", "SceneRenderer", "fovy_deg", "look_at", "plane_rotation", "to_grey"]
