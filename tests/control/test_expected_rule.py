"""The expected rule: an advantage model fitted to the TD error, and the all-actions policy gradient on it."""

from dataclasses import replace

import pytest
import torch

from pursuit.control.blind import expected_step
from pursuit.control.nac import (
    NacConfig,
    action_advantages,
    action_model_inputs,
    expected_advantage_logits,
    init_nac,
    nac_update,
)
from pursuit.control.policy import ActorConfig, actor_forward, backprop_logits, entropy_gradient, log_prob_gradient, sample_actions
from pursuit.world.eye import ACTIONS_DEG

SMALL = ActorConfig(n_visual=6, n_proprio=4, n_hidden_visual=5, n_hidden_proprio=3, output_init_scale=1.0)
ACCELERATIONS = torch.tensor(ACTIONS_DEG)


def _state_with_model(cfg: NacConfig, seed: int):
    gen = torch.Generator().manual_seed(seed)
    st = init_nac(cfg, 3, gen)
    st = replace(st, theta=st.theta + 0.3 * torch.randn(st.theta.shape, generator=gen),
                 action_model=torch.randn(st.action_model.shape, generator=gen))
    return st, torch.randn(3, 6, generator=gen), torch.randn(3, 4, generator=gen)


@pytest.mark.parametrize("bonus", [0.0, 0.1])
def test_the_actor_step_is_the_expectation_over_every_action_of_its_advantage_times_psi(bonus):
    """Σ_a π(a) Â(a) ∇log π(a), enumerated action by action, plus β ∇H: what one back-propagation of the expected
    rule's logit gradient gives."""
    cfg = NacConfig(actor=SMALL, actor_rule="expected", entropy_bonus=bonus, entropy_half_life=0)
    st, phi_v, phi_p = _state_with_model(cfg, 0)
    features = torch.cat([phi_v, phi_p], -1)
    fwd = actor_forward(SMALL, st.theta, phi_v, phi_p)
    advantages = action_advantages(st, features)  # (3, 2, 11)
    enumerated = torch.zeros_like(st.theta)
    for a in range(11):
        psi = log_prob_gradient(SMALL, st.theta, fwd, torch.full((3, 2), a))
        enumerated += (fwd.probs[..., a] * advantages[..., a])[..., None] * psi
    enumerated += bonus * entropy_gradient(SMALL, st.theta, fwd)
    got = backprop_logits(SMALL, st.theta, fwd, expected_advantage_logits(cfg, st, fwd.probs, features))
    torch.testing.assert_close(got, enumerated, rtol=1e-4, atol=1e-5)


def test_the_advantage_model_is_linear_in_the_acceleration_with_an_offset_per_action():
    cfg = NacConfig(actor=SMALL, actor_rule="expected")
    st, phi_v, phi_p = _state_with_model(cfg, 1)
    features = torch.cat([phi_v, phi_p], -1)
    advantages = action_advantages(st, features)
    for a in (0, 4, 5, 10):
        x = action_model_inputs(features, torch.full((3, 2), a))
        torch.testing.assert_close((x * st.action_model).sum(-1), advantages[..., a])
    slope = (advantages[..., 10] - advantages[..., 0] - st.action_model[..., -1] + st.action_model[..., -11]) / 3.2
    torch.testing.assert_close(slope, (st.action_model[..., :10] * features[:, None]).sum(-1))


def test_the_fit_recovers_a_representable_advantage_and_leaves_theta_alone():
    """δ = the reward when the critic and the average reward do not learn; a reward that the model can represent
    (Â of a random model) is predicted on fresh samples after the fit, and θ only moves by the actor step."""
    cfg = NacConfig(actor=SMALL, actor_rule="expected", critic_step=0.0, average_reward_step=0.0, action_model_step=0.5)
    gen = torch.Generator().manual_seed(2)
    st = init_nac(cfg, 2, gen)
    true = replace(st, action_model=torch.randn(st.action_model.shape, generator=gen))

    def sample():
        f, a = torch.randn(2, 10, generator=gen), torch.randint(0, 11, (2, 2), generator=gen)
        return f, a, (action_model_inputs(f, a) * true.action_model).sum((-2, -1))

    psi = torch.zeros_like(st.theta)
    for _ in range(3000):
        f, a, r = sample()
        st, diag = nac_update(cfg, st, f, psi, r, f, torch.ones(2, dtype=torch.bool), a)
    assert torch.equal(st.theta, true.theta)
    f, a, r = sample()
    fitted = (action_model_inputs(f, a) * st.action_model).sum((-2, -1))
    torch.testing.assert_close(fitted, r, atol=1e-3, rtol=1e-3)
    assert float(diag["advantage_residual_sq"].max()) < 1e-5
    with pytest.raises(ValueError, match="actions_prev"):
        nac_update(cfg, st, f, psi, r, f, torch.ones(2, dtype=torch.bool))


def test_the_expected_rule_learns_a_state_dependent_optimum():
    """Reward −(a_k − s_k)² with s_k = ±0.4 deg/sample² from the sign of a feature: the best action depends on the
    state, and the advantage model can represent it (c[a] = −a², u·f = 2s). The greedy policy finds it when the
    actor moves slower than the model learns (with actor_step = 1 it turns deterministic within 100 steps, on a
    model not yet fitted, and stays at a neighbour of the optimum)."""
    actor = ActorConfig(n_visual=3, n_proprio=2, n_hidden_visual=8, n_hidden_proprio=4)
    cfg = NacConfig(actor=actor, actor_rule="expected", actor_step=0.1, action_model_step=0.3,
                    entropy_bonus=0.01, entropy_half_life=0)
    gen = torch.Generator().manual_seed(0)
    st = init_nac(cfg, 2, gen)

    def observe():
        phi_v = torch.randn(2, 3, generator=gen).sign()
        return phi_v, torch.rand(2, 2, generator=gen), 0.4 * phi_v[:, :2]

    phi_v, phi_p, target = observe()
    for _ in range(3000):
        f = torch.cat([phi_v, phi_p], -1)
        fwd = actor_forward(actor, st.theta, phi_v, phi_p)
        a = sample_actions(fwd.probs, gen)
        st = expected_step(cfg, st, fwd, f, torch.zeros(2, dtype=torch.bool), torch.ones(2, dtype=torch.bool))
        r = -(ACCELERATIONS[a] - target).square().sum(-1)
        phi_v, phi_p, next_target = observe()
        st, _ = nac_update(cfg, st, f, torch.zeros_like(st.theta), r, torch.cat([phi_v, phi_p], -1),
                           torch.ones(2, dtype=torch.bool), a)
        target = next_target
    exact = 0
    for sign, best in ((-1.0, 2), (1.0, 8)):  # the indices of -0.4 and +0.4
        probs = actor_forward(actor, st.theta, torch.full((2, 3), sign), torch.full((2, 2), 0.5)).probs
        assert int((probs.argmax(-1) - best).abs().max()) <= 1
        exact += int((probs.argmax(-1) == best).sum())
    assert exact >= 6, exact  # of 8 (2 trials x 2 axes x 2 states): seed 0 gives 7, one neighbour 0.04 worse

