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
PAPER_ITERATIONS = 400_000  # the paper's training length (train.iterations)


def test_defaults_match_paper():
    assert (CFG.session_it, CFG.reset_it, CFG.first_session_type) == (5_000, 500, 1)


def test_session_types_alternate():
    assert [session_type(CFG, it) for it in (0, 4999, 5000, 9999, 10000)] == [1, 1, 2, 2, 1]
    it = np.arange(PAPER_ITERATIONS)
    types = session_type(CFG, it)
    assert set(np.unique(types)) == {1, 2}
    assert np.count_nonzero(types == 1) == np.count_nonzero(types == 2) == 200_000
    assert session_type(ScheduleConfig(first_session_type=2), 0) == 2
    assert session_index(CFG, 12_345) == 2


def test_resets_every_500():
    it = np.arange(PAPER_ITERATIONS)
    resets = np.flatnonzero(is_reset(CFG, it))
    np.testing.assert_array_equal(resets, np.arange(0, PAPER_ITERATIONS, 500))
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


def test_the_retired_total_it_loads_from_old_configs_and_is_refused_on_the_command_line(caplog, monkeypatch):
    """world.schedule.total_it was read by nothing: configs saved with it still load (with a warning that names it),
    and --set on it says what to use instead, rather than silently doing nothing."""
    import pursuit.config
    from pursuit.config import apply_overrides
    from pursuit.learn.run_config import RunConfig

    monkeypatch.setattr(pursuit.config, "_WARNED_RETIRED", set())  # warned once per process

    saved = to_dict(RunConfig())
    saved["world"]["schedule"]["total_it"] = 400_000
    with caplog.at_level("WARNING", logger="pursuit.config"):
        assert from_dict(RunConfig, saved) == RunConfig()
    assert "world.schedule.total_it" in caplog.text
    with pytest.raises(ConfigError, match="world.schedule.total_it was removed: .*train.iterations"):
        apply_overrides(RunConfig(), ["world.schedule.total_it=1000"])
    with pytest.raises(ConfigError, match="unknown setting world.schedule.no_such_key"):
        apply_overrides(RunConfig(), ["world.schedule.no_such_key=1"])

