"""The per-step metrics, taken in NumPy and Python (docs/speed.md), against the torch formulas they replaced."""
import numpy as np
import torch

from pursuit.control.policy import entropy
from pursuit.learn.loop import ACCELERATIONS, Decision, step_metrics
from pursuit.world.eye import NO_OP
from pursuit.world.scene import WorldStep


def _step(rng: np.random.Generator, session_type: int) -> WorldStep:
    z = np.zeros((55, 55), np.float32)
    return WorldStep(fine=z, coarse=z, proprio=np.zeros(16, np.float32), reset=False, iteration=3,
                     session_type=session_type, target_velocity_deg=rng.normal(size=2),
                     eye_velocity_deg=rng.normal(size=2), gaze_on_palm_m=rng.normal(scale=0.02, size=2))


def test_step_metrics_equal_the_torch_formulas_they_replaced():
    rng, g = np.random.default_rng(0), torch.Generator().manual_seed(0)
    probs = torch.softmax(torch.randn(3, 2, 11, generator=g) * 3, -1)
    diagnostics = {"pred_gain": torch.randn(3, 2, generator=g), "wins": torch.rand(3, 2, 4, generator=g) > 0.5,
                   "logit_sd_visual": torch.rand(3, generator=g), "td_error": torch.randn(3, generator=g)}
    decision = Decision(actions=rng.integers(0, 11, (3, 2)), reward=torch.randn(3, generator=g), probs=probs,
                        td_error=torch.randn(3, generator=g), phi_v=torch.rand(3, 512, generator=g),
                        diagnostics=diagnostics)
    steps = [_step(rng, 1 + i % 2) for i in range(3)]
    for trial in range(3):
        row, p, s = step_metrics(decision, steps, 3.0, trial), probs[trial], steps[trial]
        expected = (p.double().numpy() * ACCELERATIONS).sum(-1)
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
