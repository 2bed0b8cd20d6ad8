"""Eye motor model (paper Eq. 1): action mapping, velocity and position limits, zeroing at a limit."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pursuit.config import ConfigError
from pursuit.world.eye import (
    ACTIONS_DEG,
    N_ACTIONS,
    EyeConfig,
    EyeState,
    action_deg,
    reset_eye,
    reset_eye_where,
    step_eye,
)

CFG = EyeConfig()


def test_action_mapping():
    assert N_ACTIONS == 11 and ACTIONS_DEG[5] == 0.0
    np.testing.assert_array_equal(action_deg(np.arange(11)), ACTIONS_DEG)
    np.testing.assert_array_equal(action_deg(np.array([[0, 10]])), [[-1.6, 1.6]])
    with pytest.raises(ValueError):
        action_deg(np.array([11]))
    with pytest.raises(ValueError):
        action_deg(np.array([0.5]))


def test_reset_and_one_step():
    s = reset_eye(CFG, 3)
    assert s.position_deg.shape == (3, 2) and not s.position_deg.any() and not s.velocity_deg.any()
    s = step_eye(CFG, s, np.array([[10, 0], [5, 5], [7, 3]]))
    np.testing.assert_allclose(s.velocity_deg, [[1.6, -1.6], [0, 0], [0.2, -0.2]])
    np.testing.assert_allclose(s.position_deg, s.velocity_deg)  # θ += v after v += a
    s2 = step_eye(CFG, s, np.full((3, 2), 5))
    np.testing.assert_allclose(s2.position_deg, 2 * s.velocity_deg)


def test_velocity_saturates():
    s = reset_eye(CFG, 1)
    for _ in range(3):
        s = step_eye(CFG, s, np.array([[10, 0]]))
    np.testing.assert_allclose(s.velocity_deg, [[3.0, -3.0]])


def test_zeroing_at_limit():
    s = EyeState(np.array([[39.0, -29.5]]), np.array([[2.5, -2.0]]))
    s = step_eye(CFG, s, np.array([[5, 5]]))
    np.testing.assert_allclose(s.position_deg, [[40.0, -30.0]])
    np.testing.assert_allclose(s.velocity_deg, [[0.0, 0.0]])
    # pushing further keeps it pinned; pulling back leaves the limit at once
    s = step_eye(CFG, s, np.array([[10, 0]]))
    np.testing.assert_allclose(s.position_deg, [[40.0, -30.0]])
    np.testing.assert_allclose(s.velocity_deg, [[0.0, 0.0]])
    s = step_eye(CFG, s, np.array([[0, 10]]))
    np.testing.assert_allclose(s.position_deg, [[38.4, -28.4]])
    np.testing.assert_allclose(s.velocity_deg, [[-1.6, 1.6]])


@settings(max_examples=50, deadline=None)
@given(actions=st.lists(st.tuples(st.integers(0, 10), st.integers(0, 10)), min_size=1, max_size=200))
def test_limits_never_exceeded(actions):
    s = reset_eye(CFG, 1)
    for a in actions:
        prev = s.position_deg
        s = step_eye(CFG, s, np.array([a]))
        assert np.all(np.abs(s.velocity_deg) <= 3.0 + 1e-12)
        assert abs(s.position_deg[0, 0]) <= 40.0 and abs(s.position_deg[0, 1]) <= 30.0
        assert np.all(np.abs(s.position_deg - prev) <= 3.0 + 1e-12)
        at_lim = np.abs(s.position_deg[0]) >= [40.0, 30.0]
        assert np.all(s.velocity_deg[0][at_lim] * np.sign(s.position_deg[0][at_lim]) <= 0)


def test_reset_where_and_state_round_trip():
    s = step_eye(CFG, reset_eye(CFG, 2), np.array([[10, 10], [0, 0]]))
    r = reset_eye_where(CFG, s, np.array([True, False]))
    np.testing.assert_array_equal(r.position_deg[0], [0, 0])
    np.testing.assert_array_equal(r.velocity_deg[0], [0, 0])
    np.testing.assert_array_equal(r.position_deg[1], s.position_deg[1])
    back = EyeState.from_state(s.state())
    np.testing.assert_array_equal(back.position_deg, s.position_deg)
    np.testing.assert_array_equal(back.velocity_deg, s.velocity_deg)


def test_config_validation():
    with pytest.raises(ConfigError):
        EyeConfig(home_deg=(50.0, 0.0))
    with pytest.raises(ConfigError):
        EyeConfig(velocity_limit_deg=0.0)
