"""The per-step metrics, taken in Python (docs/speed.md), against the array formulas they replaced."""
import numpy as np
import pytest
import torch

from pursuit.control.policy import entropy
from pursuit.learn.loop import ACCELERATIONS, Decision, step_metrics
from pursuit.world.eye import NO_OP
from pursuit.world.scene import WorldStep


def _step(rng: np.random.Generator, session_type: int, eye_at_limit: bool = False,
          gaze_off_plane: bool = False) -> WorldStep:
    """A step with the world's float32 readings; the eye at the velocity limit (3 deg/sample) or the optical axis
    missing the palm plane (NaN gaze) on request."""
    z = np.zeros((55, 55), np.float32)
    eye = rng.normal(size=2).astype(np.float32)
    eye[0] = 3.0 if eye_at_limit else eye[0]
    gaze = np.full(2, np.nan, np.float32) if gaze_off_plane else rng.normal(scale=0.04, size=2).astype(np.float32)
    return WorldStep(fine=z, coarse=z, proprio=np.zeros(16, np.float32), reset=False, iteration=3,
                     session_type=session_type, target_velocity_deg=rng.normal(size=2).astype(np.float32),
                     eye_velocity_deg=eye, gaze_on_palm_m=gaze)


def test_step_metrics_equal_the_array_formulas_they_replaced():
    rng, g = np.random.default_rng(0), torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(3, 2, 11, generator=g) * 3, -1)
    diagnostics = {"pred_gain": torch.randn(3, 2, generator=g), "wins": torch.rand(3, 2, 4, generator=g) > 0.5,
                   "logit_sd_visual": torch.rand(3, generator=g), "td_error": torch.randn(3, generator=g)}
    decision = Decision(actions=rng.integers(0, 11, (3, 2)), reward=torch.randn(3, generator=g), probs=probs,
                        td_error=torch.randn(3, generator=g), phi_v=torch.rand(3, 512, generator=g),
                        diagnostics=diagnostics)
    steps = [_step(rng, 1, eye_at_limit=True), _step(rng, 2), _step(rng, 2, gaze_off_plane=True)]
    for trial, s in enumerate(steps):
        row, p = step_metrics(decision, steps, 3.0, trial), probs[trial]
        expected = (p.double().numpy() * ACCELERATIONS).sum(-1)
        err = s.target_velocity_deg - s.eye_velocity_deg
        seen = s.foveated_slip_deg()
        assert row["slip_sq"] == pytest.approx(float(err @ err) / 2, rel=1e-6)
        assert row["target_speed_sq"] == pytest.approx(float(s.target_velocity_deg @ s.target_velocity_deg) / 2, rel=1e-6)
        assert row["at_velocity_limit"] == float(np.any(np.abs(s.eye_velocity_deg) >= 3.0 - 1e-6))
        assert row["gaze_on_hand"] == float(np.linalg.norm(s.gaze_on_palm_m) <= 0.04)
        assert row["_m_ideal_pan"] == float(seen[0]) and row["_m_ideal_sq_tilt"] == float(seen[1]) ** 2
        want = {"reward": float(decision.reward[trial]), "entropy_pan": float(entropy(p)[0]),
                "entropy_tilt": float(entropy(p)[1]), "pmax": float(p.max(-1).values.mean()),
                "p_no_op": float(p[:, NO_OP].mean()), "td_error_sq": float(decision.td_error[trial] ** 2),
                "_m_expected_pan": float(expected[0]), "_m_cross_tilt": float(s.foveated_slip_deg()[1] * expected[1]),
                "pred_gain": float(diagnostics["pred_gain"][trial].mean()),
                "wins": float(diagnostics["wins"][trial].float().mean()),
                "logit_sd_visual": float(diagnostics["logit_sd_visual"][trial])}
        for key, value in want.items():
            assert np.isclose(row[key], value, rtol=1e-6, atol=1e-7), key
        assert "td_error" not in row and row["action_pan"] == decision.actions[trial, 0]


def test_observation_tensors_stack_each_trials_foveae_and_readings():
    from pursuit.learn.loop import observation_tensors

    rng = np.random.default_rng(1)
    steps = [WorldStep(fine=rng.random((55, 55), np.float32), coarse=rng.random((55, 55), np.float32),
                       proprio=rng.random(16).astype(np.float32), reset=bool(i), iteration=0, session_type=1,
                       target_velocity_deg=np.zeros(2), eye_velocity_deg=np.zeros(2), gaze_on_palm_m=np.zeros(2))
             for i in range(3)]
    windows, proprio, reset = observation_tensors(steps)
    assert windows.dtype == proprio.dtype == torch.float32 and windows.shape == (3, 2, 55, 55)
    assert torch.equal(windows, torch.from_numpy(np.stack([np.stack([s.fine, s.coarse]) for s in steps])))
    assert torch.equal(proprio, torch.from_numpy(np.stack([s.proprio for s in steps])))
    assert reset.tolist() == [False, True, True]
