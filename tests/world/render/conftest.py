"""Fixtures for the robot model, kinematics and renderer tests: one cached model and one renderer per backend."""

from __future__ import annotations

import numpy as np
import pytest

from pursuit.world.kinematics import Kinematics
from pursuit.world.render import MujocoUnavailable, RenderConfig, require_mujoco_gl
from pursuit.world.robot import RobotConfig, build_robot_model


def pytest_collection_modifyitems(config, items):
    """Tests that use the MuJoCo renderer carry the ``mujoco`` marker (deselect with -m 'not mujoco')."""
    for item in items:
        callspec = getattr(item, "callspec", None)
        uses_mj = "mj" in getattr(item, "fixturenames", ()) or (callspec and callspec.params.get("backend") == "mj")
        if item.path.parent.name == "render" and uses_mj:
            item.add_marker(pytest.mark.mujoco)


# Poses within +-12 deg of home, fixed so that failures reproduce.
BABBLE_OFFSETS = np.array([[8.0, -6.0, 10.0, -9.0], [-11.0, 9.0, -7.0, 5.0], [4.0, 11.0, -12.0, 10.0]])


@pytest.fixture(scope="session")
def model_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("robot-cache")


@pytest.fixture(scope="session")
def robot(model_cache):
    return build_robot_model(RobotConfig(cache_dir=str(model_cache)))


@pytest.fixture(scope="session")
def kin(robot):
    return Kinematics(robot)


@pytest.fixture(scope="session")
def pb(robot):
    from pursuit.world.render.pybullet_backend import PybulletRenderer

    r = PybulletRenderer(RenderConfig(backend="pybullet"), robot)
    yield r
    r.close()


@pytest.fixture(scope="session")
def mj(robot):
    try:
        require_mujoco_gl()
    except MujocoUnavailable as err:
        pytest.skip(f"MuJoCo backend unavailable: no GL context could be created ({err})")
    from pursuit.world.render.mujoco_backend import MujocoRenderer

    r = MujocoRenderer(RenderConfig(backend="mujoco"), robot)
    yield r
    r.close()


def _pose(renderer, arm_deg, eye_deg=(0.0, 0.0)):
    renderer.set_arm(np.asarray(arm_deg, np.float64))
    renderer.set_eye(np.asarray(eye_deg, np.float64))
    return renderer


@pytest.fixture(scope="session")
def pose():
    """``pose(renderer, arm_deg (4,), eye_deg (2,))`` sets both (deg) and returns the renderer."""
    return _pose


@pytest.fixture(scope="session")
def babble_offsets():
    return BABBLE_OFFSETS
