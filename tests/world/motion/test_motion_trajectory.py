"""mstraj and arm babbling: timing rules, bounds, continuity, checkpointing."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pursuit.config import ConfigError, from_dict, to_dict
from pursuit.rng import numpy_stream
from pursuit.world.trajectory import (
    BabbleConfig,
    Babbler,
    BatchBabbler,
    babble_trajectory,
    mstraj,
    quintic,
    segment_samples,
)

DT = 0.04


def _speed_bound(qd_max, n_acc):
    """Largest per-sample step, deg: RTB's blends overshoot the segment speed by 1.5x in the first/last half
    blend, and by 1 + 1.875/n_acc inside when n_acc is odd (the half blend is rounded up)."""
    interior = 1 + (1.875 / n_acc if n_acc % 2 else 0.0)
    return qd_max * DT * max(1.52, interior)


def _acc_bound(qd_max, n_acc):
    n_acc2 = -(-n_acc // 2)
    return qd_max * DT * (4 / n_acc2 + 3 / n_acc + 11.6 * (n_acc % 2) / n_acc**2)


def test_quintic_boundary_conditions():
    q0, q1, v0, v1 = np.array([1.0, -2.0]), np.array([3.0, 0.5]), np.array([2.0, 0.0]), np.array([-1.0, 4.0])
    n, dt = 2000, 1e-3
    q = quintic(q0, q1, n, v0, v1, dt)
    assert q.shape == (n + 1, 2)
    np.testing.assert_allclose(q[0], q0)
    np.testing.assert_allclose(q[-1], q1)
    np.testing.assert_allclose((q[1] - q[0]) / dt, v0, atol=1e-2)
    np.testing.assert_allclose((q[-1] - q[-2]) / dt, v1, atol=1e-2)
    acc = np.diff(q, 2, axis=0) / dt**2
    np.testing.assert_allclose(acc[0], 0, atol=0.1)
    np.testing.assert_allclose(acc[-1], 0, atol=0.1)


def test_mstraj_single_segment_timing():
    # 0.2 s blend = 5 samples (not 6: the ceil must survive 0.2/0.04 = 5.000000000000001)
    q = mstraj(np.array([[10.0]]), DT, 0.2, np.array([25.0]), np.array([0.0]))
    n_seg = segment_samples(np.array([10.0]), 3, 5, np.array([25.0]), DT)
    assert n_seg == 3 + 10  # half blend + ceil(10 / 25 / 0.04)
    assert len(q) == 3 + (n_seg - 6) + 3
    assert q[-1, 0] == pytest.approx(10.0)
    lin = q[3 : 3 + n_seg - 6, 0]
    np.testing.assert_allclose(np.diff(lin), 10.0 / (n_seg * DT) * DT)  # constant velocity dq / T


def test_mstraj_minimum_segment_is_two_blends():
    q = mstraj(np.array([[0.01, 0.0]]), DT, 0.16, 100.0, np.zeros(2))
    assert len(q) == 2 * 4  # even n_acc: the length is exactly the segment time


@settings(max_examples=40, deadline=None)
@given(
    via=st.lists(st.tuples(*[st.floats(-12, 12)] * 3), min_size=1, max_size=6),
    n_acc=st.integers(2, 8),
    qd=st.floats(5.0, 60.0),
)
def test_mstraj_properties(via, n_acc, qd):
    via = np.array(via)
    q0 = np.zeros(3)
    q = mstraj(via, DT, n_acc * DT, qd, q0)
    n_acc2 = -(-n_acc // 2)
    prev, total = q0, 0
    for k, v in enumerate(via):
        n_blend = n_acc2 if k == 0 else n_acc
        n_seg = segment_samples(v - prev, n_blend, n_acc, np.full(3, qd), DT)
        assert n_seg >= 2 * n_acc
        assert np.all(np.abs(v - prev) / (n_seg * DT) <= qd + 1e-9)  # the slowest axis sets the time
        assert n_seg == 2 * n_acc or np.any(np.abs(v - prev) / qd > (n_seg - 1 - n_blend) * DT - 1e-9)
        total += n_blend + n_seg - 2 * n_acc2
        prev = v
    assert len(q) == total + n_acc2
    np.testing.assert_allclose(q[-1], via[-1], atol=1e-9)  # only the last via point is reached
    hull_lo = np.minimum(via.min(0), q0) - 1e-9
    hull_hi = np.maximum(via.max(0), q0) + 1e-9
    assert np.all(q >= hull_lo) and np.all(q <= hull_hi)
    steps = np.diff(np.vstack([q0, q]), axis=0)
    assert np.abs(steps).max() <= _speed_bound(qd, n_acc) + 1e-9
    assert np.abs(np.diff(steps, axis=0)).max() <= _acc_bound(qd, n_acc) + 1e-9


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**16), t_acc=st.sampled_from([0.08, 0.16, 0.2, 0.24]), qd=st.floats(10.0, 50.0))
def test_babble_bounds(seed, t_acc, qd):
    cfg = BabbleConfig(t_acc_s=t_acc, qd_max_deg_s=(qd,), chunk_via=8)
    q = babble_trajectory(cfg, numpy_stream(seed, "world.babble"), 600)
    assert q.shape == (600, 4)
    dev = q - cfg.home
    assert np.abs(dev).max() <= cfg.amplitude_deg + 1e-9
    steps = np.diff(np.vstack([cfg.home, q]), axis=0)  # starts at home, at rest
    assert np.abs(steps[0]).max() < qd * DT
    assert np.abs(steps).max() <= _speed_bound(qd, cfg.n_acc) + 1e-9
    assert np.abs(np.diff(steps, axis=0)).max() <= _acc_bound(qd, cfg.n_acc) + 1e-9


def test_babbler_equals_mstraj_over_the_same_via_points():
    cfg = BabbleConfig(chunk_via=5)
    rng = numpy_stream(1, "world.babble")
    q = Babbler(cfg, rng).take(200)
    via = numpy_stream(1, "world.babble").uniform(cfg.home - 12, cfg.home + 12, size=(200, 4))
    ref = mstraj(via, cfg.dt_s, cfg.t_acc_s, cfg.qd_max, cfg.home)
    np.testing.assert_allclose(q, ref[:200], atol=1e-12)


def test_babbler_checkpoint_resume_is_exact():
    cfg = BabbleConfig(chunk_via=7)
    a = Babbler(cfg, numpy_stream(2, "world.babble"))
    a.take(123)
    saved = a.state()
    tail_a = np.stack([a.next_sample().copy() for _ in range(500)])
    b = Babbler.from_state(cfg, saved)
    np.testing.assert_array_equal(tail_a, b.take(500))


def test_batch_babbler_shapes_and_state():
    cfg = BabbleConfig()
    bb = BatchBabbler(cfg, [numpy_stream(0, f"world.babble.{i}") for i in range(3)])
    x = bb.next_sample()
    assert x.shape == (3, 4) and not np.allclose(x[0], x[1])
    state = bb.state()
    y = bb.next_sample()
    np.testing.assert_array_equal(BatchBabbler.from_state(cfg, state).next_sample(), y)


def test_restart_starts_at_pose():
    cfg = BabbleConfig()
    b = Babbler(cfg, numpy_stream(0, "world.babble"))
    b.take(10)
    b.restart(cfg.home + 3.0)
    assert np.abs(b.next_sample() - (cfg.home + 3.0)).max() < 1.6 * 25 * DT


def test_babble_config_validation_and_round_trip():
    cfg = BabbleConfig(qd_max_deg_s=(20.0, 25.0, 30.0, 35.0))
    assert from_dict(BabbleConfig, to_dict(cfg)) == cfg
    np.testing.assert_array_equal(cfg.qd_max, [20, 25, 30, 35])
    with pytest.raises(ConfigError):
        BabbleConfig(qd_max_deg_s=(20.0, 25.0))
    with pytest.raises(ConfigError):
        BabbleConfig(qd_max_deg_s=(0.0,))
    assert BabbleConfig().n_acc == 5
