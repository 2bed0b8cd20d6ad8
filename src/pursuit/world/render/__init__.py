"""World layer, rendering: eye renderers of the iCub scene. ``make_renderer(cfg, robot)`` returns a ``Renderer``.

Backends: ``pybullet`` (CPU TinyRenderer, needs only pip) and ``mujoco`` (offscreen OpenGL through EGL or OSMesa,
about twice as fast on CPU and the GPU path). ``auto`` picks MuJoCo when a GL context can be created.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys

from pursuit.world.render.base import RenderConfig, Renderer, SceneRenderer, fovy_deg, look_at, to_grey
from pursuit.world.robot import RobotModel

log = logging.getLogger(__name__)

GL_HELP = (
    "MuJoCo needs an offscreen OpenGL platform. On Debian/Ubuntu install EGL with "
    "`apt-get install -y libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0` (then MUJOCO_GL=egl), or OSMesa with "
    "`apt-get install -y libosmesa6` (then MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa); the Python package is "
    "`pip install mujoco==4.0.1`. Or use backend = \"pybullet\", which needs no system libraries."
)
# A GLFW context "succeeds" headless with only a warning, so the probe also makes a MuJoCo render context.
_PROBE = (
    "import mujoco; c = mujoco.GLContext(8, 8); c.make_current(); "
    "r = mujoco.MjrContext(mujoco.MjModel.from_xml_string('<mujoco/>'), mujoco.mjtFontScale.mjFONTSCALE_100); "
    "r.free(); c.free()"
)
_gl_platform: str | None = None  # the MUJOCO_GL value that worked in this process, once probed
_PROBED_ENV = "PURSUIT_MUJOCO_GL_PROBED"  # set with MUJOCO_GL after a probe, so that child processes trust it


class MujocoUnavailable(RuntimeError):
    """MuJoCo or its OpenGL libraries are missing; the message says what to install."""


def _gl_env(platform: str) -> dict[str, str]:
    env = {"MUJOCO_GL": platform}
    if platform == "osmesa":
        env["PYOPENGL_PLATFORM"] = "osmesa"
    return env


def _probe(platform: str) -> str:
    """Try a GL context in a subprocess (MUJOCO_GL is read once at import, so we cannot retry in-process)."""
    try:
        out = subprocess.run([sys.executable, "-c", _PROBE], env={**os.environ, **_gl_env(platform)},
                             capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as err:
        return str(err)
    return "" if out.returncode == 0 else (out.stderr.strip().splitlines() or ["failed"])[-1]


def require_mujoco_gl() -> str:
    """Choose and set ``MUJOCO_GL`` (the user's value, else egl, else osmesa) before mujoco is imported.

    Returns:
        The GL platform in use.

    Raises:
        MujocoUnavailable: mujoco is not installed or no GL context can be created; names the packages to install.
    """
    global _gl_platform
    if _gl_platform is not None:
        return _gl_platform
    inherited = os.environ.get(_PROBED_ENV)
    if inherited and inherited == os.environ.get("MUJOCO_GL"):  # a parent process probed it (world processes,
        _gl_platform = inherited                                 # study workers): 0.6 s saved per process
        return inherited
    if "mujoco" in sys.modules:  # already imported by someone else: its platform is fixed
        candidates = [os.environ.get("MUJOCO_GL", "glfw")]
    else:
        candidates = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else ["egl", "osmesa"]
    errors = []
    for platform in candidates:
        err = _probe(platform)
        if not err:
            os.environ.update({**_gl_env(platform), _PROBED_ENV: platform})
            _gl_platform = platform
            return platform
        errors.append(f"MUJOCO_GL={platform}: {err}")
    raise MujocoUnavailable("cannot create a MuJoCo GL context (" + "; ".join(errors) + "). " + GL_HELP)


def make_renderer(cfg: RenderConfig, robot: RobotModel) -> Renderer:
    """Build the configured backend's renderer; ``auto`` falls back to pybullet when MuJoCo cannot render."""
    backend = cfg.backend
    if backend == "auto":
        try:
            require_mujoco_gl()
            backend = "mujoco"
        except MujocoUnavailable as err:
            log.info("MuJoCo unavailable (%s); using pybullet", err)
            backend = "pybullet"
    if backend == "mujoco":
        from pursuit.world.render.mujoco_backend import MujocoRenderer

        log.info("renderer: MuJoCo (MUJOCO_GL=%s)", require_mujoco_gl())
        return MujocoRenderer(cfg, robot)
    from pursuit.world.render.pybullet_backend import PybulletRenderer

    log.info("renderer: pybullet TinyRenderer")
    return PybulletRenderer(cfg, robot)


__all__ = [
    "GL_HELP",
    "MujocoUnavailable",
    "RenderConfig",
    "Renderer",
    "SceneRenderer",
    "fovy_deg",
    "look_at",
    "make_renderer",
    "require_mujoco_gl",
    "to_grey",
]
