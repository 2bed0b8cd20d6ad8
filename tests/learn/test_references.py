"""The reachability references (oracle, supervised actor) and the closed-loop gain diagnostic."""

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from pursuit.control.policy import ActorConfig, actor_forward, init_actor
from pursuit.learn.metrics import GAIN_MOMENTS, closed_loop_gain
from pursuit.learn.references import (
    ACCELERATIONS,
    Recording,
    SupervisedConfig,
    _batch_probs,
    adam_step,
    fit_supervised_actor,
    oracle_actions,
    policy_probs,
)


def test_oracle_takes_the_acceleration_nearest_the_slip():
    step = SimpleNamespace(target_velocity_deg=np.array([0.55, -2.0]), eye_velocity_deg=np.array([0.2, 0.0]))
    pan, tilt = oracle_actions(step)
    assert ACCELERATIONS[pan] == 0.4 and ACCELERATIONS[tilt] == -1.6  # slips 0.35 and -2.0


def test_batch_forward_equals_the_actor():
    cfg = ActorConfig()
    theta = 5 * init_actor(cfg, 1, torch.Generator().manual_seed(0))
    phi_v, phi_p = torch.randn(7, 512), torch.randn(7, 16)
    ref = actor_forward(cfg, theta.expand(7, -1, -1), phi_v, phi_p).probs
    assert torch.allclose(_batch_probs(cfg, theta, Recording(phi_v, phi_p, None, None)), ref, atol=1e-6)


def test_supervised_actor_learns_a_linear_read_out_of_the_slip():
    """Features that hold the slip linearly (plus noise dimensions): the fitted actor's gain approaches 1."""
    gen = torch.Generator().manual_seed(0)
    n, cfg = 3000, ActorConfig(n_visual=20, n_proprio=4, n_hidden_visual=16, n_hidden_proprio=4)
    ideal = (torch.randn(n, 2, generator=gen) * 0.7).clamp(-2, 2)
    mix = torch.randn(2, 20, generator=gen)
    phi_v = ideal @ mix + 0.1 * torch.randn(n, 20, generator=gen)
    oracle = (ideal[..., None] - torch.from_numpy(ACCELERATIONS).float()).abs().argmin(-1)
    data = Recording(phi_v, torch.randn(n, 4, generator=gen), oracle, ideal)
    _, fit = fit_supervised_actor(cfg, data, SupervisedConfig(epochs=300, lr=1e-2))
    assert fit["accuracy"] > 0.6 and fit["gain_pan"] > 0.8 and fit["gain_tilt"] > 0.8


def test_closed_loop_gain_recovers_slope_and_correlation():
    rng = np.random.default_rng(0)
    ideal = rng.normal(0, 0.7, 5000)
    for slope, noise in ((0.25, 0.0), (0.9, 0.3)):
        expected = slope * ideal - 0.1 + noise * rng.normal(size=ideal.size)
        moments = dict(zip(GAIN_MOMENTS, (ideal.mean(), expected.mean(), (ideal**2).mean(), (expected**2).mean(),
                                          (ideal * expected).mean()), strict=True))
        out = closed_loop_gain(moments, "pan")
        assert math.isclose(out["gain_pan"], slope, abs_tol=0.02)
        assert math.isclose(out["gain_corr_pan"], np.corrcoef(ideal, expected)[0, 1], abs_tol=1e-6)


def test_the_distilled_actor_fits_probabilities_and_one_hot_ones_are_the_oracles_fit(one_thread):
    """Soft targets that are the oracle's one-hot actions give the oracle fit; a blind actor fitted to a teacher
    whose choices depend only on φ_p learns the teacher's probabilities (cross-entropy near the teacher's entropy)."""
    gen = torch.Generator().manual_seed(1)
    n, cfg = 300, ActorConfig(n_visual=6, n_proprio=4, n_hidden_visual=5, n_hidden_proprio=8)
    phi_p = torch.randn(n, 4, generator=gen)
    oracle = torch.randint(0, 11, (n, 2), generator=gen)
    data = Recording(torch.zeros(n, 6), phi_p, oracle, torch.randn(n, 2, generator=gen))
    scfg = SupervisedConfig(epochs=30)
    hard, _ = fit_supervised_actor(cfg, data, scfg)
    soft, _ = fit_supervised_actor(cfg, data, scfg, torch.nn.functional.one_hot(oracle, 11).float())
    assert torch.allclose(hard, soft, atol=1e-6)
    teacher_theta = 3 * init_actor(replace(cfg, output_init_scale=1.0), 1, torch.Generator().manual_seed(2))
    teacher = policy_probs(cfg, teacher_theta, data)
    _, fit = fit_supervised_actor(cfg, data, SupervisedConfig(epochs=600, lr=1e-2), teacher)
    teacher_entropy = float(-(teacher * teacher.clamp_min(1e-12).log()).sum(-1).mean())
    assert fit["cross_entropy"] - teacher_entropy < 0.05 and fit["accuracy"] > 0.8  # KL(teacher || fit) < 0.05 nats


def test_the_reference_fit_follows_the_protocol_and_takes_the_study_s_epochs():
    """By default the references record min(6, n) trajectories as long as the test's; a study may set the fit's
    passes of Adam (the smoke preset's 20), and a bad value is refused naming the setting."""
    from pursuit.config import ConfigError
    from pursuit.experiments.study import study_config
    from pursuit.learn.evaluate import EvalConfig, reference_fit_config

    paper = reference_fit_config(EvalConfig())
    assert (paper.n_trajectories, paper.length_it, paper.epochs) == (6, 1000, 200)
    smoke = study_config("smoke")
    fit = reference_fit_config(smoke.final, smoke.reference_epochs)
    assert (fit.n_trajectories, fit.length_it, fit.epochs) == (2, 20, 20)
    with pytest.raises(ConfigError, match="reference_epochs"):
        study_config("smoke", ["reference_epochs=0"])


@pytest.mark.parametrize("weight_decay", [0.0, 1e-3])
def test_adam_step_is_torch_adam_bit_for_bit(weight_decay):
    """The references' written-out Adam (it spares each process torch.optim's import of torch._dynamo) takes the
    steps torch.optim.Adam takes, to the last bit, on gradients that change with the parameters."""
    gen = torch.Generator().manual_seed(0)
    start, target = torch.randn(3, 40, generator=gen), torch.randn(3, 40, generator=gen)
    ours, theirs = start.clone().requires_grad_(True), start.clone().requires_grad_(True)
    opt = torch.optim.Adam([theirs], lr=3e-3, weight_decay=weight_decay)
    moments = torch.zeros_like(ours), torch.zeros_like(ours)
    for step in range(1, 31):
        for p in (ours, theirs):
            p.grad = None
            (torch.sin(3 * p) * target).sum().backward()
        opt.step()
        with torch.no_grad():
            adam_step(ours, ours.grad, moments, step, 3e-3, weight_decay)
        assert torch.equal(ours, theirs), step
    assert not torch.equal(ours, start)
