"""Curriculum schedule: alternating session types, resets every 500 iterations, parked arm pose."""

import numpy as np
import pytest

from pursuit.config import ConfigError, from_dict, to_dict
from pursuit.world.schedule import (
    ARM_REST_DEG,
    ArmRestConfig,
    ScheduleConfig,
    is_reset,
    is_session_start,
    reset_index,
    session_index,
    session_type,
)

CFG = ScheduleConfig()


def test_defaults_match_paper():
    assert (CFG.total_it, CFG.session_it, CFG.reset_it, CFG.first_session_type) == (400_000, 5_000, 500, 1)
    assert CFG.n_sessions == 80


def test_session_types_alternate():
    assert [session_type(CFG, it) for it in (0, 4999, 5000, 9999, 10000)] == [1, 1, 2, 2, 1]
    it = np.arange(CFG.total_it)
    types = session_type(CFG, it)
    assert set(np.unique(types)) == {1, 2}
    assert np.count_nonzero(types == 1) == np.count_nonzero(types == 2) == 200_000
    assert session_type(ScheduleConfig(first_session_type=2), 0) == 2
    assert session_index(CFG, 12_345) == 2


def test_resets_every_500():
    it = np.arange(CFG.total_it)
    resets = np.flatnonzero(is_reset(CFG, it))
    np.testing.assert_array_equal(resets, np.arange(0, CFG.total_it, 500))
    assert is_reset(CFG, 0) and is_reset(CFG, 1000) and not is_reset(CFG, 999)
    assert reset_index(CFG, 1499) == 2
    # every session starts with a reset, and a texture never spans two sessions
    starts = np.flatnonzero(is_session_start(CFG, it))
    assert set(starts) <= set(resets)


def test_validation_and_round_trip():
    assert from_dict(ScheduleConfig, to_dict(CFG)) == CFG
    with pytest.raises(ConfigError):
        ScheduleConfig(session_it=5000, reset_it=300)
    with pytest.raises(ConfigError):
        ScheduleConfig(first_session_type=3)


def test_arm_rest_pose():
    assert ARM_REST_DEG == (0.0, 20.0, 0.0, 20.0)
    assert ArmRestConfig().pose.shape == (4,)
    with pytest.raises(ConfigError):
        ArmRestConfig(pose_deg=(0.0, 1.0))
