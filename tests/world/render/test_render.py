"""Both eye renderers: hand in view at home, same scene in both backends, texture orientation, output contracts."""

from __future__ import annotations

import numpy as np
import pytest

from pursuit.world.render import GL_HELP, MujocoUnavailable, RenderConfig, make_renderer
from pursuit.world.render.base import plane_rotation

OUT_OF_VIEW_ARM = (10.0, 10.0, 0.0, 15.0)  # arm down by the side


def _coverage(mask):
    c = (mask.shape[0] - 55) // 2
    return mask[c:c + 55, c:c + 55].mean(), mask.mean()


def _check_home(renderer, arm, pose):
    mask = pose(renderer, arm).hand_mask_window()
    assert mask.shape == (110, 110) and mask.dtype == bool
    fine, coarse = _coverage(mask)
    assert fine >= 0.8 and coarse >= 0.6
    rows, cols = np.nonzero(mask[27:82, 27:82])
    assert abs(rows.mean() - 27) < 8 and abs(cols.mean() - 27) < 8  # centred in the fine window


def test_home_hand_fills_the_window_pybullet(pb, robot, pose):
    _check_home(pb, robot.cfg.home_arm_deg, pose)


def test_home_hand_fills_the_window_mujoco(mj, robot, pose):
    _check_home(mj, robot.cfg.home_arm_deg, pose)


def _iou(a, b):
    return (a & b).sum() / max(1, (a | b).sum())


def test_backends_render_the_same_hand(pb, mj, robot, pose, babble_offsets):
    home = np.array(robot.cfg.home_arm_deg)
    for offset in np.vstack([np.zeros(4), babble_offsets]):
        arm = home + offset
        # Gaze just beside the palm point, so the window holds hand edges as well as hand (a full mask is trivial).
        eye = pb.kin.gaze_angles_to_point(pb.kin.palm_center(arm[None]))[0] + np.array([6.0, -6.0])
        a = pose(pb, arm, eye).hand_mask_window()
        b = pose(mj, arm, eye).hand_mask_window()
        assert 0.3 < a.mean() < 0.97, f"test pose should show hand edges, got coverage {a.mean():.2f}"
        assert _iou(a, b) >= 0.9, f"IoU {_iou(a, b):.3f} at offset {offset}"


def _texture_point(renderer, u, v):
    """World point of texture coordinates (u right, v down, in [0,1]) on the default plane."""
    center, normal, size = renderer.DEFAULT_PLANE
    rot = plane_rotation(normal)
    return center + rot[:, 1] * (u - 0.5) * size[0] + rot[:, 2] * (0.5 - v) * size[1]


@pytest.mark.parametrize("backend", ["pb", "mj"])
def test_texture_is_upright_and_not_mirrored(backend, request, robot, pose):
    r = request.getfixturevalue(backend)
    tex = np.zeros((64, 96), np.float32)
    tex[:32, :48] = 1.0  # bright top-left quadrant as the robot sees it
    r.set_texture(tex)
    try:
        for (u, v), bright in (((0.25, 0.25), True), ((0.75, 0.25), False), ((0.25, 0.75), False)):
            eye = r.kin.gaze_angles_to_point(_texture_point(r, u, v)[None])[0]
            pose(r, OUT_OF_VIEW_ARM, eye)
            assert not r.hand_mask_window()[50:60, 50:60].any()
            centre = r.render_window()[50:60, 50:60].mean()
            assert (centre > 0.8) if bright else (centre < 0.1), (u, v, centre)
    finally:
        r.set_texture(np.full((64, 96), 0.5, np.float32))


@pytest.mark.parametrize("backend", ["pb", "mj"])
def test_window_is_the_centre_of_the_full_image(backend, request, robot, pose):
    r = pose(request.getfixturevalue(backend), robot.cfg.home_arm_deg, (3.0, 2.0))
    tex = np.random.default_rng(0).random((128, 192)).astype(np.float32)
    r.set_texture(tex)
    win, full = r.render_window(), r.render_full()
    assert win.shape == (110, 110) and win.dtype == np.float32 and 0 <= win.min() and win.max() <= 1
    assert full.shape == (240, 320, 3) and full.dtype == np.uint8
    crop = full[65:175, 105:215].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32) / 255
    assert np.mean(np.abs(crop - win) > 4 / 255) < 0.02
    third = r.render_third_person()
    assert third.ndim == 3 and third.shape[2] == 3 and third.dtype == np.uint8 and third.std() > 5


def test_pybullet_texture_ids_are_cached(pb):
    a, b = np.zeros((16, 16), np.float32), np.ones((16, 16), np.float32)
    pb.set_texture(a)
    first = pb._texture_id
    pb.set_texture(b)
    pb.set_texture(a)
    assert pb._texture_id == first and len(pb._textures) >= 2


@pytest.mark.parametrize("backend", ["pb", "mj"])
def test_plane_moves_and_resizes(backend, request, pose):
    r = pose(request.getfixturevalue(backend), OUT_OF_VIEW_ARM)
    r.set_texture(np.full((8, 8), 1.0, np.float32))
    center, normal, size = r.DEFAULT_PLANE
    try:
        assert r.render_window().mean() > 0.8
        r.set_plane(center + np.array([0.0, 3.0, 0.0]), normal, size)  # moved out of view
        assert r.render_window().mean() < 0.5 or r.render_window().std() < 1e-3
        r.set_plane(center, normal, np.array([0.02, 0.02]))  # shrunk to a small square in the centre
        img = r.render_window()
        assert img[52:58, 52:58].mean() > 0.8 and img[:10, :10].mean() != pytest.approx(img[55, 55])
    finally:
        r.set_plane(center, normal, size)
        r.set_texture(np.full((8, 8), 0.5, np.float32))


def test_a_child_process_trusts_its_parents_gl_probe_only_for_the_same_platform(monkeypatch):
    """A probe costs a subprocess (0.6 s); world processes and study workers inherit the parent's result through
    the environment, but only while MUJOCO_GL still names the platform that was probed."""
    import pursuit.world.render as render

    probed = []
    monkeypatch.setattr(render, "_probe", lambda platform: probed.append(platform) or "")
    for mujoco_gl, expected_probes in (("osmesa", []), ("egl", ["egl"])):
        monkeypatch.setattr(render, "_gl_platform", None)
        monkeypatch.setenv("MUJOCO_GL", mujoco_gl)
        monkeypatch.setenv(render._PROBED_ENV, "osmesa")
        probed.clear()
        assert render.require_mujoco_gl() == mujoco_gl
        assert probed == expected_probes


def test_make_renderer_auto_falls_back_to_pybullet(monkeypatch, robot):
    import pursuit.world.render as render

    monkeypatch.setattr(render, "_gl_platform", None)
    monkeypatch.delenv(render._PROBED_ENV, raising=False)
    monkeypatch.setattr(render, "_probe", lambda platform: "libEGL.so.1: cannot open shared object file")
    with pytest.raises(MujocoUnavailable, match="libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0"):
        render.require_mujoco_gl()
    assert "libosmesa6" in GL_HELP
    r = make_renderer(RenderConfig(backend="auto"), robot)
    try:
        assert type(r).__name__ == "PybulletRenderer"
    finally:
        r.close()


def test_box_texcoords_project_each_triangle_onto_the_plane_it_faces():
    from pursuit.world.render.mujoco_backend import box_texcoords

    facing_z = [[0.0, 0.0, 0.5], [0.04, 0.0, 0.5], [0.0, 0.08, 0.51]]  # nearly horizontal: (u, v) = (x, y) / tile
    facing_x = [[0.3, 0.0, 0.0], [0.3, 0.08, 0.0], [0.31, 0.0, 0.04]]  # nearly vertical, facing x: (y, z) / tile
    uv = box_texcoords(np.array(facing_z + facing_x), tile_m=0.08)
    assert uv.shape == (6, 2)
    np.testing.assert_allclose(uv[:3], [[0, 0], [0.5, 0], [0, 1]])
    np.testing.assert_allclose(uv[3:], [[0, 0], [1, 0], [0, 0.5]])


def test_textured_hand_shows_texture_where_the_official_hand_is_uniform(mj, robot, pose):
    """The option's point: patch contrast on the hand, with the same silhouette (docs/controller.md, "The textured hand")."""
    from pursuit.world.render.mujoco_backend import MujocoRenderer

    textured = MujocoRenderer(RenderConfig(backend="mujoco", hand_texture="dead_leaves"), robot)
    try:
        views = [pose(r, robot.cfg.home_arm_deg) for r in (mj, textured)]
        (plain, skin), masks = [v.render_window() for v in views], [v.hand_mask_window() for v in views]
    finally:
        textured.close()
    np.testing.assert_array_equal(masks[0], masks[1])
    centre = np.s_[27:83, 27:83]
    assert masks[0][centre].all()  # the fine window sees only the hand
    assert skin[centre].std() > 5 * plain[centre].std()


def test_textured_hand_needs_mujoco(robot):
    from pursuit.config import ConfigError
    from pursuit.world.render.pybullet_backend import PybulletRenderer

    with pytest.raises(ConfigError, match="hand_texture.*MuJoCo"):
        RenderConfig(backend="pybullet", hand_texture="dead_leaves")
    with pytest.raises(ConfigError, match="needs the MuJoCo backend"):  # "auto" that fell back to pybullet
        PybulletRenderer(RenderConfig(backend="auto", hand_texture="dead_leaves"), robot)


def test_mujoco_texture_that_fits_its_allocation_is_written_in_place_and_renders_as_a_recompiled_one(mj, robot, pose):
    """A smaller texture overwrites the allocation without a recompile (the plane's texture changes shape with
    its distance); the image is the one a renderer compiled for that texture shows; a larger one recompiles once,
    when next rendered."""
    from pursuit.world.render.mujoco_backend import MujocoRenderer

    rng = np.random.default_rng(3)
    big, small, other = (rng.random(shape).astype(np.float32) for shape in ((300, 420), (170, 250), (200, 96)))
    compiles = []
    real = mj._compile
    mj._compile = lambda: compiles.append(1) or real()
    try:
        eye = mj.kin.gaze_angles_to_point(_texture_point(mj, 0.4, 0.45)[None])[0]
        mj.set_texture(big)
        mj.render_window()  # the model is compiled when next needed: now, for the big texture
        n = len(compiles)
        for texture in (small, other):
            mj.set_texture(texture)  # both fit the big one's allocation
            assert len(compiles) == n
            fresh = MujocoRenderer(RenderConfig(backend="mujoco"), robot)
            try:
                fresh.set_texture(texture)  # larger than its 8 x 8 start: compiled for this shape
                a = pose(mj, OUT_OF_VIEW_ARM, eye).render_window()
                b = pose(fresh, OUT_OF_VIEW_ARM, eye).render_window()
            finally:
                fresh.close()
            assert a.std() > 0.05 and np.array_equal(a, b)
        mj.set_texture(rng.random((320, 430)).astype(np.float32))  # larger than any so far: compiled again
        assert len(compiles) == n
        mj.render_window()
        mj.render_window()
        assert len(compiles) == n + 1  # once, at the next render
    finally:
        mj._compile = real
        mj.set_texture(np.full((8, 8), 0.5, np.float32))


def test_mujoco_set_up_calls_before_the_first_render_compile_the_model_once(mj, robot, pose, monkeypatch):
    """A world's start sets the plane's size and its first texture; the model is built once, at the first render,
    and shows what a renderer that was compiled at every step shows (the already warm one, ``mj``)."""
    from pursuit.world.render.mujoco_backend import MujocoRenderer

    compiles = []
    real = MujocoRenderer._compile
    monkeypatch.setattr(MujocoRenderer, "_compile", lambda self: compiles.append(1) or real(self))
    texture = np.random.default_rng(4).random((150, 210)).astype(np.float32)
    center, normal, size = np.array([0.6, 0.0, 0.3]), np.array([-1.0, 0.0, 0.0]), np.array([1.1, 0.9])
    fresh = MujocoRenderer(RenderConfig(backend="mujoco"), robot)
    try:
        fresh.set_plane(center, normal, size)
        fresh.set_texture(texture)
        eye = mj.kin.gaze_angles_to_point(center[None])[0]
        a = pose(fresh, OUT_OF_VIEW_ARM, eye).render_window()
        assert len(compiles) == 1
        mj.set_plane(center, normal, size)
        mj.set_texture(texture)
        b = pose(mj, OUT_OF_VIEW_ARM, eye).render_window()
    finally:
        fresh.close()
        mj.set_plane(*MujocoRenderer.DEFAULT_PLANE)
        mj.set_texture(np.full((8, 8), 0.5, np.float32))
    assert a.std() > 0.02 and np.array_equal(a, b)


def test_mujoco_renderer_closed_before_any_render_frees_its_context_once(mj, robot):  # mj: skips without GL
    """The model is built lazily, so a renderer may close with no model: its GL context is still freed, and a
    second close does nothing."""
    from pursuit.world.render.mujoco_backend import MujocoRenderer

    fresh = MujocoRenderer(RenderConfig(backend="mujoco"), robot)
    assert fresh.model is None
    fresh.close()
    assert fresh.gl is None and fresh.ctx is None
    fresh.close()


def test_mujoco_framebuffer_fits_the_largest_configured_image_and_its_size_changes_no_image(mj, robot, pose):
    """The offscreen buffer is as large as the largest image the config asks for (the third-person view here),
    and a renderer with a larger buffer draws the same window and full eye image bit for bit; an image wider than
    the 1024 px the buffer used to have renders whole."""
    from pursuit.world.render.mujoco_backend import MujocoRenderer, framebuffer_px

    assert framebuffer_px(RenderConfig(backend="mujoco")) == (480, 360)
    assert framebuffer_px(RenderConfig(backend="mujoco", full_width_px=1300, window_px=400)) == (1300, 400)
    texture = np.random.default_rng(5).random((200, 300)).astype(np.float32)
    wide = MujocoRenderer(RenderConfig(backend="mujoco", third_person_px=(1100, 800)), robot)
    try:
        images = []
        for r in (mj, wide):
            r.set_texture(texture)
            pose(r, OUT_OF_VIEW_ARM)
            images.append((r.render_window(), r.render_full()))
        (win_a, full_a), (win_b, full_b) = images
        assert win_a.std() > 0.05 and np.array_equal(win_a, win_b) and np.array_equal(full_a, full_b)
        view = wide.render_third_person()
        assert view.shape == (800, 1100, 3)
        assert view[:, 1024:].std() > 1.0  # drawn past the old buffer's edge, not left blank
    finally:
        wide.close()
        mj.set_texture(np.full((8, 8), 0.5, np.float32))
