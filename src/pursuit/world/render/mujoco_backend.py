"""World layer, rendering: the MuJoCo backend (MjSpec from the same trimmed URDF, offscreen OpenGL via EGL or OSMesa).

Only public MuJoCo APIs are used: ``GLContext``, ``MjrContext``, ``mjv_updateScene``, ``mjr_render``,
``mjr_readPixels`` and ``mjr_uploadTexture``. The eye image comes from a camera on ``r_eye`` (``quat=[0,1,0,0]``:
MuJoCo cameras look along -z with +y up, ours along +z with +y down); ``mj_kinematics`` poses the bodies.
``MUJOCO_GL`` must be set before ``mujoco`` is imported; :func:`pursuit.world.render.mujoco_gl_backend` does it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pursuit.world.dead_leaves import dead_leaves
from pursuit.world.render.base import RenderConfig, SceneRenderer, plane_rotation
from pursuit.world.robot import ARM_JOINTS, EYE_JOINTS, EYE_LINK, HAND_LINK, WRIST_JOINTS, RobotModel, load_mesh

# The hand's texture (docs/controller.md, "The textured hand"): one fixed dead-leaves tile, the same for every run.
HAND_TILE_PX = 512
HAND_TILE_M = 0.08  # the tile repeats every 8 cm on the hand's surface
HAND_TEXTURE_SEED = 0
HAND_GREY_RANGE = (0.3, 0.9)  # grey levels of the darkest and brightest disks


def _mujoco():
    """Import mujoco after choosing a GL platform (raises MujocoUnavailable with install hints)."""
    from pursuit.world.render import require_mujoco_gl

    require_mujoco_gl()
    import mujoco

    return mujoco


def _quat_wxyz(rot: np.ndarray) -> np.ndarray:
    mujoco = _mujoco()
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, np.float64).reshape(9))
    return q


def _spec_from_urdf(robot: RobotModel):
    """MjSpec of the trimmed URDF with visuals kept and fixed links unfused (docs/world.md §5.3)."""
    mujoco = _mujoco()
    xml = robot.urdf_path.read_text()
    block = (f'<mujoco><compiler discardvisual="false" fusestatic="false" strippath="true" '
             f'meshdir="{robot.mesh_dir}"/></mujoco>')
    head, sep, tail = xml.partition(">")  # after the opening <robot ...> tag
    return mujoco.MjSpec.from_string(head + sep + block + tail)


def framebuffer_px(cfg: RenderConfig) -> tuple[int, int]:
    """The offscreen framebuffer (width, height): the largest image ``cfg`` has this renderer draw (the window, the
    full eye image, the third-person view). Its size does not change an image (tested); a smaller one makes each GL
    context cheaper to create (its 4× multisampled buffers), about 0.05 s of the 0.12 s at 1024 × 1024."""
    return (max(cfg.window_px, cfg.full_width_px, cfg.third_person_px[0]),
            max(cfg.window_px, cfg.full_height_px, cfg.third_person_px[1]))


def box_texcoords(vertices: np.ndarray, tile_m: float) -> np.ndarray:
    """Box-mapped texture coordinates of a triangle soup.

    Args:
        vertices: (3T, 3) m, three consecutive rows per triangle.
        tile_m: the texture's side on the surface, m.

    Returns:
        (3T, 2) texture coordinates (in tiles; the texture repeats): each triangle's corners projected onto the
        coordinate plane its normal is closest to, so no face stretches the texture by more than 1 / cos(54.7 deg) = 1.7.
    """
    tris = np.asarray(vertices, np.float64).reshape(-1, 3, 3)
    facing = np.abs(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])).argmax(1)  # (T,) 0=x 1=y 2=z
    in_plane = np.array([[1, 2], [0, 2], [0, 1]])[facing]  # (T, 2) the two axes spanning that plane
    uv = np.take_along_axis(tris, np.repeat(in_plane[:, None, :], 3, 1), 2) / tile_m
    return uv.reshape(-1, 2)


class MujocoRenderer(SceneRenderer):
    """MuJoCo eye renderer; see :class:`pursuit.world.render.base.Renderer` for the methods.

    Args:
        cfg: camera and lighting.
        robot: the built robot model.
    """

    def __init__(self, cfg: RenderConfig, robot: RobotModel):
        super().__init__(cfg, robot)
        mujoco = self.mj = _mujoco()
        self._framebuffer_px = framebuffer_px(cfg)
        self.gl = mujoco.GLContext(*self._framebuffer_px)
        self.gl.make_current()
        self._plane = [np.asarray(x, np.float64) for x in self.DEFAULT_PLANE]
        self._plane_quat: tuple[bytes | None, np.ndarray | None] = (None, None)  # (normal's bytes, its quaternion)
        self._tex = np.full((8, 8), 128, np.uint8)
        self._hand_tile: np.ndarray | None = None  # (512, 512) grey in [0, 1], made on first use
        self.ctx, self.model, self._tex_capacity = None, None, 0
        self._stale = True  # the model is built when first needed, once the scene's set-up calls have come

    def _ready(self) -> None:
        """Build the model if a set-up call made it stale: a world's start (plane size, then its first texture) then
        costs one compilation instead of three."""
        if self._stale:
            self._compile()

    def _compile(self) -> None:
        """(Re)build model, data, scene and GL context: when first needed, and when the plane size or texture shape
        changes."""
        mj = self.mj
        self._stale = False
        spec = _spec_from_urdf(self.robot)
        spec.visual.global_.offwidth, spec.visual.global_.offheight = self._framebuffer_px
        spec.visual.headlight.active = 0
        spec.body(EYE_LINK).add_camera(name="reye", quat=[0, 1, 0, 0], fovy=60.0)
        self._add_light(spec)
        self._add_plane(spec)
        if self.cfg.hand_texture == "dead_leaves":
            self._texture_hand(spec)
        self.model = spec.compile()
        self.data = mj.MjData(self.model)
        m = self.model
        m.vis.map.znear, m.vis.map.zfar = self.cfg.near_m / m.stat.extent, self.cfg.far_m / m.stat.extent
        self.cam_id = mj.mj_name2id(m, mj.mjtObj.mjOBJ_CAMERA, "reye")
        self.tex_id = mj.mj_name2id(m, mj.mjtObj.mjOBJ_TEXTURE, "plane_tex")
        self._tex_capacity = self._tex.size  # texels allocated for the plane's texture in m.tex_data
        self.plane_geom = mj.mj_name2id(m, mj.mjtObj.mjOBJ_GEOM, "plane_geom")
        self._qadr = {n: m.jnt_qposadr[mj.mj_name2id(m, mj.mjtObj.mjOBJ_JOINT, n)]
                      for n in ARM_JOINTS + WRIST_JOINTS + EYE_JOINTS}
        self.scene = mj.MjvScene(m, maxgeom=256)
        for flag in (mj.mjtRndFlag.mjRND_SHADOW, mj.mjtRndFlag.mjRND_REFLECTION, mj.mjtRndFlag.mjRND_SKYBOX):
            self.scene.flags[flag] = 0
        self.opt, self.pert, self.cam = mj.MjvOption(), mj.MjvPerturb(), mj.MjvCamera()
        self.gl.make_current()
        if self.ctx is not None:
            self.ctx.free()
        self.ctx = mj.MjrContext(m, mj.mjtFontScale.mjFONTSCALE_100)
        mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN, self.ctx)
        self._apply_wrist(self.wrist_deg)
        self._apply_arm()
        self._apply_eye()
        self._move_plane()

    def _add_light(self, spec) -> None:
        c, mj = self.cfg, self.mj
        direction = -np.asarray(c.light_direction, np.float64)  # MuJoCo: direction the light travels
        spec.worldbody.add_light(type=mj.mjtLightType.mjLIGHT_DIRECTIONAL, dir=direction / np.linalg.norm(direction),
                                 ambient=[c.ambient] * 3, diffuse=[c.diffuse] * 3, specular=[c.specular] * 3,
                                 castshadow=False, pos=[0, 0, 2])

    def _add_plane(self, spec) -> None:
        """A mocap body with a textured quad: x = normal, y = right, z = up, like the pybullet quad."""
        mj = self.mj
        hw, hh = self._plane[2][0] / 2, self._plane[2][1] / 2
        h, w = self._tex.shape
        tex = spec.add_texture(name="plane_tex", type=mj.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
        tex.data = np.repeat(self._tex[::-1, :, None], 3, 2).tobytes()  # OpenGL rows start at the bottom
        mat = spec.add_material(name="plane_mat", rgba=[1, 1, 1, 1], specular=0.0, shininess=0.0, reflectance=0.0)
        mat.textures[mj.mjtTextureRole.mjTEXROLE_RGB] = "plane_tex"
        mesh = spec.add_mesh(name="plane_quad", inertia=mj.mjtMeshInertia.mjMESH_INERTIA_SHELL)
        mesh.uservert = [0, -hw, -hh, 0, hw, -hh, 0, hw, hh, 0, -hw, hh]
        mesh.userface = [0, 1, 2, 0, 2, 3]
        mesh.usertexcoord = [0, 0, 1, 0, 1, 1, 0, 1]
        # Explicit inertia: a flat quad's own inertia is degenerate and the body never moves dynamically anyway.
        body = spec.worldbody.add_body(name="plane", mocap=True, explicitinertial=True, mass=1.0, inertia=[1, 1, 1])
        body.add_geom(name="plane_geom", type=mj.mjtGeom.mjGEOM_MESH, meshname="plane_quad", material="plane_mat",
                      contype=0, conaffinity=0)

    def _texture_hand(self, spec) -> None:
        """Give the hand's meshes box-mapped texture coordinates and a dead-leaves texture.

        STL meshes carry no texture coordinates, and MuJoCo's automatic mapping of a 2D texture projects along one
        axis (streaks on faces parallel to it). So each hand mesh becomes a user mesh with the same vertices, and
        each triangle takes (u, v) from the two world-scale coordinates of the plane it faces most (box mapping).
        """
        mj = self.mj
        if self._hand_tile is None:  # made once: the model is recompiled whenever the plane's texture shape changes
            lo, hi = (r * HAND_TILE_PX / (HAND_TILE_M * 1e3) for r in self.cfg.hand_texture_radii_mm)  # mm -> texels
            leaves = dead_leaves(np.random.default_rng(HAND_TEXTURE_SEED), HAND_TILE_PX, HAND_TILE_PX, lo, hi)
            self._hand_tile = HAND_GREY_RANGE[0] + (HAND_GREY_RANGE[1] - HAND_GREY_RANGE[0]) * leaves
        grey = self._hand_tile
        tex = spec.add_texture(name="hand_tex", type=mj.mjtTexture.mjTEXTURE_2D, width=HAND_TILE_PX,
                               height=HAND_TILE_PX, nchannel=3)
        tex.data = np.repeat((grey * 255 + 0.5).astype(np.uint8)[:, :, None], 3, 2).tobytes()
        mat = spec.add_material(name="hand_mat", rgba=[1, 1, 1, 1], specular=0.0, shininess=0.0, reflectance=0.0)
        mat.textures[mj.mjtTextureRole.mjTEXROLE_RGB] = "hand_tex"
        for geom in spec.body(HAND_LINK).geoms:
            mesh = spec.mesh(geom.meshname)
            vertices = load_mesh(Path(self.robot.mesh_dir) / Path(mesh.file).name).reshape(-1, 3) * mesh.scale
            uv_mesh = spec.add_mesh(name=f"{geom.meshname}_uv", inertia=mj.mjtMeshInertia.mjMESH_INERTIA_SHELL)
            uv_mesh.uservert = vertices.reshape(-1).tolist()
            uv_mesh.userface = list(range(len(vertices)))
            uv_mesh.usertexcoord = box_texcoords(vertices, HAND_TILE_M).reshape(-1).tolist()
            geom.meshname, geom.material, geom.rgba = uv_mesh.name, "hand_mat", [1, 1, 1, 1]

    def _apply_arm(self) -> None:
        if self._stale:  # applied by the compilation
            return
        for name, value in zip(ARM_JOINTS, self.arm_deg):
            self.data.qpos[self._qadr[name]] = np.radians(value)

    def _apply_wrist(self, wrist_deg: np.ndarray) -> None:
        if self._stale:
            return
        for name, value in zip(WRIST_JOINTS, wrist_deg):
            self.data.qpos[self._qadr[name]] = np.radians(value)

    def _apply_eye(self) -> None:
        if self._stale:
            return
        for name, value in zip(EYE_JOINTS, self.eye_deg):
            self.data.qpos[self._qadr[name]] = np.radians(value)

    def set_plane(self, center_world: np.ndarray, normal: np.ndarray, size_m: np.ndarray) -> None:
        """See :meth:`Renderer.set_plane`. A new size recompiles the model (when next needed; rare)."""
        size = np.asarray(size_m, np.float64).reshape(2)
        resize = not np.array_equal(size, self._plane[2])
        self._plane = [np.asarray(center_world, np.float64).reshape(3), np.asarray(normal, np.float64).reshape(3), size]
        self._stale = self._stale or resize
        if not self._stale:
            self._move_plane()

    def _move_plane(self) -> None:
        self.data.mocap_pos[0] = self._plane[0]
        normal = self._plane[1].tobytes()
        if self._plane_quat[0] != normal:  # the plane turns rarely, and moves at every step
            self._plane_quat = (normal, _quat_wxyz(plane_rotation(self._plane[1])))
        self.data.mocap_quat[0] = self._plane_quat[1]

    def set_texture(self, image: np.ndarray) -> None:
        """See :meth:`Renderer.set_texture`. A texture that fits the plane texture's allocation in the model (the
        largest shape compiled so far) is written in place, with the model's width and height set to its shape, and
        re-uploaded; a larger one recompiles the model (when next needed). Both render the same image (tested), but a
        recompile costs about 0.3 s, and the plane's texture changes shape at every new distance (it is low-passed
        for it)."""
        tex = (np.clip(np.asarray(image, np.float32), 0, 1) * 255 + 0.5).astype(np.uint8)
        if np.array_equal(tex, self._tex):
            return
        self._tex = tex
        if self._stale or tex.size > self._tex_capacity:
            self._stale = True
            return
        m = self.model
        adr, n = m.tex_adr[self.tex_id], tex.size * 3
        m.tex_height[self.tex_id], m.tex_width[self.tex_id] = tex.shape
        m.tex_data[adr:adr + n] = np.repeat(tex[::-1, :, None], 3, 2).reshape(-1)
        self.gl.make_current()
        self.mj.mjr_uploadTexture(m, self.ctx, self.tex_id)

    def _update_scene(self, cam_pose: np.ndarray, fovy: float) -> None:
        """Kinematics and scene update; the eye uses the r_eye camera, any other pose overrides the GL camera."""
        self._ready()
        mj, m = self.mj, self.model
        mj.mj_kinematics(m, self.data)
        mj.mj_camlight(m, self.data)
        m.cam_fovy[self.cam_id] = fovy
        self.cam.type, self.cam.fixedcamid = mj.mjtCamera.mjCAMERA_FIXED, self.cam_id
        mj.mjv_updateScene(m, self.data, self.opt, self.pert, self.cam, mj.mjtCatBit.mjCAT_ALL, self.scene)
        if cam_pose is not self.eye_pose:
            half = self.cfg.near_m * np.tan(np.radians(fovy) / 2)
            for glcam in self.scene.camera:
                glcam.pos, glcam.forward, glcam.up = cam_pose[:3, 3], cam_pose[:3, 2], -cam_pose[:3, 1]
                glcam.frustum_center, glcam.frustum_bottom, glcam.frustum_top = 0.0, -half, half
                glcam.frustum_near, glcam.frustum_far = self.cfg.near_m, self.cfg.far_m

    def _draw(self, width: int, height: int) -> np.ndarray:
        mj = self.mj
        self.gl.make_current()
        viewport = mj.MjrRect(0, 0, width, height)
        mj.mjr_render(viewport, self.scene, self.ctx)
        rgb = np.empty((height, width, 3), np.uint8)
        mj.mjr_readPixels(rgb, None, viewport, self.ctx)
        return rgb[::-1]

    def _render(self, cam_pose: np.ndarray, fovy: float, width: int, height: int) -> np.ndarray:
        self._update_scene(cam_pose, fovy)
        return self._draw(width, height).copy()

    def _render_mask(self, cam_pose: np.ndarray, fovy: float, width: int, height: int) -> np.ndarray:
        mj = self.mj
        self._update_scene(cam_pose, fovy)
        seg_flags = (mj.mjtRndFlag.mjRND_SEGMENT, mj.mjtRndFlag.mjRND_IDCOLOR)
        for flag in seg_flags:
            self.scene.flags[flag] = 1
        try:
            rgb = self._draw(width, height).astype(np.int64)
        finally:
            for flag in seg_flags:
                self.scene.flags[flag] = 0
        segid = rgb[..., 0] + (rgb[..., 1] << 8) + (rgb[..., 2] << 16) - 1  # -1 = background
        geoms = self.scene.geoms
        is_robot = np.array([geoms[i].objtype == mj.mjtObj.mjOBJ_GEOM and geoms[i].objid != self.plane_geom
                             for i in range(self.scene.ngeom)] + [False])
        return is_robot[np.where(segid >= 0, np.minimum(segid, self.scene.ngeom), self.scene.ngeom)]

    def camera_pose(self) -> np.ndarray:
        """MuJoCo's own world pose (4,4) of the eye camera in our convention (for cross-checking)."""
        self._ready()
        self.mj.mj_kinematics(self.model, self.data)
        self.mj.mj_camlight(self.model, self.data)  # camera poses are computed here, not in mj_kinematics
        pose = np.eye(4)
        rot = self.data.cam_xmat[self.cam_id].reshape(3, 3)
        pose[:3, :3] = rot * np.array([1.0, -1.0, -1.0])  # MuJoCo camera: -z forward, +y up
        pose[:3, 3] = self.data.cam_xpos[self.cam_id]
        return pose

    def close(self) -> None:
        if self.gl is None:
            return
        self.gl.make_current()
        if self.ctx is not None:  # None when the model was never built (no render)
            self.ctx.free()
            self.ctx = None
        self.gl.free()
        self.gl = None


__all__ = ["MujocoRenderer", "box_texcoords", "framebuffer_px"]
