"""Actor gradients and the natural actor-critic on a problem with a known optimum."""

import pytest
import torch

from pursuit.control.nac import NacConfig, critic_value, init_nac, nac_update
from pursuit.control.policy import (
    ActorConfig,
    actor_forward,
    entropy,
    init_actor,
    log_prob_gradient,
    sample_actions,
)

SMALL = ActorConfig(n_visual=6, n_proprio=4, n_hidden_visual=5, n_hidden_proprio=3, output_init_scale=1.0)


def test_log_prob_gradient_matches_finite_differences():
    gen = torch.Generator().manual_seed(0)
    theta = init_actor(SMALL, 2, gen).double()
    theta += 0.3 * torch.randn(theta.shape, generator=gen, dtype=torch.float64)
    phi_v = torch.randn(2, 6, generator=gen, dtype=torch.float64)
    phi_p = torch.randn(2, 4, generator=gen, dtype=torch.float64)
    actions = torch.tensor([[0, 7], [10, 3]])

    def log_pi(th):
        probs = actor_forward(SMALL, th, phi_v, phi_p).probs
        return probs.gather(-1, actions[..., None]).squeeze(-1).log()  # (B, 2)

    psi = log_prob_gradient(SMALL, theta, actor_forward(SMALL, theta, phi_v, phi_p), actions)
    eps = 1e-6
    for idx in torch.randperm(theta.shape[-1], generator=gen)[:40]:
        bump = torch.zeros_like(theta)
        bump[..., idx] = eps
        numeric = (log_pi(theta + bump) - log_pi(theta - bump)) / (2 * eps)
        assert torch.allclose(psi[..., idx], numeric, atol=1e-7), idx


def test_initial_policy_near_uniform_and_sampling_reproducible():
    cfg = ActorConfig()
    theta = init_actor(cfg, 1, torch.Generator().manual_seed(1))
    probs = actor_forward(cfg, theta, torch.randn(1, 512), torch.randn(1, 16)).probs
    assert torch.allclose(probs.sum(-1), torch.ones(1, 2))
    assert entropy(probs).min() > 2.2  # ln 11 = 2.40
    a1 = sample_actions(probs, torch.Generator().manual_seed(5))
    a2 = sample_actions(probs, torch.Generator().manual_seed(5))
    assert torch.equal(a1, a2) and a1.shape == (1, 2) and int(a1.max()) <= 10


def test_sampling_follows_probabilities():
    probs = torch.tensor([[[0.0] * 10 + [1.0], [0.5] + [0.0] * 9 + [0.5]]]).expand(4000, 2, 11)
    a = sample_actions(probs, torch.Generator().manual_seed(0))
    assert (a[:, 0] == 10).all()
    frac = (a[:, 1] == 0).float().mean()
    assert 0.45 < frac < 0.55 and ((a[:, 1] == 0) | (a[:, 1] == 10)).all()


@pytest.mark.parametrize(("rule", "step"), [("natural", 0.03), ("vanilla", 0.3)])
def test_nac_learns_bandit_optimum(rule, step):
    """Irrelevant random features; reward -(|a_pan - 8|^2 + |a_tilt - 2|^2)/25. Optimum: pan 8, tilt 2. The natural
    rule finds it exactly; the vanilla gradient, whose step does not grow as adjacent actions' rewards get close,
    gets within one action of it in the same 3,000 steps."""
    actor = ActorConfig(n_visual=3, n_proprio=2, n_hidden_visual=8, n_hidden_proprio=4)
    cfg = NacConfig(actor=actor, actor_rule=rule, actor_step=step)
    gen = torch.Generator().manual_seed(0)
    st = init_nac(cfg, 2, gen)  # two independent trials learn side by side
    best = torch.tensor([8, 2])

    def observe():
        return torch.rand(2, 3, generator=gen), torch.rand(2, 2, generator=gen)

    phi_v, phi_p = observe()
    fwd = actor_forward(cfg.actor, st.theta, phi_v, phi_p)
    a = sample_actions(fwd.probs, gen)
    psi = log_prob_gradient(cfg.actor, st.theta, fwd, a)
    f_prev = torch.cat([phi_v, phi_p], -1)
    rewards = []
    for _ in range(3000):
        r = -((a - best) ** 2).sum(-1).float() / 25
        rewards.append(r)
        phi_v, phi_p = observe()
        f = torch.cat([phi_v, phi_p], -1)
        st, _ = nac_update(cfg, st, f_prev, psi, r, f, torch.ones(2, dtype=torch.bool))
        fwd = actor_forward(cfg.actor, st.theta, phi_v, phi_p)
        a = sample_actions(fwd.probs, gen)
        psi = log_prob_gradient(cfg.actor, st.theta, fwd, a)
        f_prev = f
    early, late = torch.stack(rewards[:200]).mean(), torch.stack(rewards[-200:]).mean()
    if rule == "natural":
        assert torch.equal(fwd.probs.argmax(-1), best.expand(2, 2))
        assert early < -1.0 and late > -0.2, (early, late)
    else:
        assert (fwd.probs.argmax(-1) - best).abs().max() <= 1
        assert late > -0.05 and late > early / 4, (early, late)  # a quarter of the early loss or less
    assert torch.isfinite(critic_value(st, f)).all()


def test_update_skipped_when_not_allowed():
    cfg = NacConfig(actor=SMALL)
    st = init_nac(cfg, 2, torch.Generator().manual_seed(0))
    f = torch.randn(2, 10)
    psi = torch.randn_like(st.theta)
    new, _ = nac_update(cfg, st, f, psi, torch.tensor([-1.0, -1.0]), f, torch.tensor([False, True]))
    assert torch.equal(new.theta[0], st.theta[0]) and not torch.equal(new.theta[1], st.theta[1])
    assert int(new.n_updates[0]) == 0 and int(new.n_updates[1]) == 1


def test_entropy_gradient_matches_finite_differences():
    from pursuit.control.policy import entropy_gradient

    gen = torch.Generator().manual_seed(3)
    theta = init_actor(SMALL, 2, gen).double() + 0.3 * torch.randn(2, 2, 1, generator=gen, dtype=torch.float64)
    theta += 0.3 * torch.randn(theta.shape, generator=gen, dtype=torch.float64)
    phi_v = torch.randn(2, 6, generator=gen, dtype=torch.float64)
    phi_p = torch.randn(2, 4, generator=gen, dtype=torch.float64)
    grad = entropy_gradient(SMALL, theta, actor_forward(SMALL, theta, phi_v, phi_p))
    eps = 1e-6
    for idx in torch.randperm(theta.shape[-1], generator=gen)[:40]:
        bump = torch.zeros_like(theta)
        bump[..., idx] = eps
        numeric = (entropy(actor_forward(SMALL, theta + bump, phi_v, phi_p).probs)
                   - entropy(actor_forward(SMALL, theta - bump, phi_v, phi_p).probs)) / (2 * eps)
        assert torch.allclose(grad[..., idx], numeric, atol=1e-7), idx


def test_entropy_step_raises_entropy_and_respects_allowed():
    from pursuit.control.nac import entropy_step
    from pursuit.control.policy import entropy_gradient

    cfg = NacConfig(actor=SMALL, entropy_bonus=0.5, actor_step=0.02)  # a small step: local ascent
    st = init_nac(cfg, 2, torch.Generator().manual_seed(0))
    st.theta += torch.randn(st.theta.shape, generator=torch.Generator().manual_seed(1))  # a sharp policy
    phi_v, phi_p = torch.randn(2, 6), torch.randn(2, 4)
    fwd = actor_forward(SMALL, st.theta, phi_v, phi_p)
    new = entropy_step(cfg, st, entropy_gradient(SMALL, st.theta, fwd), torch.tensor([True, False]))
    h_old, h_new = entropy(fwd.probs), entropy(actor_forward(SMALL, new.theta, phi_v, phi_p).probs)
    assert (h_new[0] > h_old[0]).all()
    assert torch.equal(new.theta[1], st.theta[1])


def test_pathway_logits_add_up_to_the_policy():
    cfg = ActorConfig()
    theta = init_actor(cfg, 1, torch.Generator().manual_seed(1))
    fwd = actor_forward(cfg, theta, torch.randn(1, 512), torch.randn(1, 16))
    b_out = theta[..., -11:]
    assert torch.allclose(torch.softmax(fwd.logits_visual + fwd.logits_proprio + b_out, -1), fwd.probs, atol=1e-6)


def test_td_normalise_makes_the_actor_step_independent_of_the_reward_scale():
    cfg = NacConfig(actor=SMALL, actor_rule="vanilla", td_normalise=True, actor_step=0.1)
    thetas = []
    for scale in (1.0, 10.0):
        gen = torch.Generator().manual_seed(0)
        st = init_nac(cfg, 1, torch.Generator().manual_seed(1))
        for _ in range(20):
            f_prev, f = torch.randn(1, 10, generator=gen), torch.randn(1, 10, generator=gen)
            psi = torch.randn(st.theta.shape, generator=gen)
            st, _ = nac_update(cfg, st, f_prev, psi, scale * torch.randn(1, generator=gen), f, torch.tensor([True]))
        thetas.append(st.theta)
    assert torch.allclose(thetas[0], thetas[1], atol=1e-5)


def test_the_annealed_actor_step_is_constant_then_halves_every_half_life():
    from pursuit.control.nac import actor_step_now

    n = torch.tensor([0, 999, 1000, 1500, 2000, 3000])
    cfg = NacConfig(actor_step=0.04, actor_step_half_life=500.0, actor_step_anneal_start=1000)
    expected = torch.tensor([0.04, 0.04, 0.04, 0.02, 0.01, 0.0025])
    torch.testing.assert_close(actor_step_now(cfg, n), expected)
    torch.testing.assert_close(actor_step_now(NacConfig(actor_step=0.04), n), torch.full((6,), 0.04))


def test_the_actor_moves_by_the_annealed_step():
    """One update at 1.5 half-lives into the anneal moves θ by 2^-1.5 of the constant step's move."""
    from dataclasses import replace

    base = NacConfig(entropy_bonus=0.0)
    annealed = replace(base, actor_step_half_life=100.0, actor_step_anneal_start=50)
    gen = torch.Generator().manual_seed(3)
    state = replace(init_nac(base, 2, gen), n_updates=torch.tensor([200, 200]))
    n = state.theta.shape[-1]
    args = (torch.randn(2, 528, generator=gen), torch.randn(2, 2, n, generator=gen), torch.tensor([1.0, -1.0]),
            torch.randn(2, 528, generator=gen), torch.tensor([True, True]))
    moves = [nac_update(cfg, state, *args)[0].theta - state.theta for cfg in (base, annealed)]
    torch.testing.assert_close(moves[1], moves[0] * 2**-1.5)


def test_the_average_of_theta_follows_theta_without_changing_it():
    """With actor_average_half_life = h the average moves 1 - 2^(-1/h) of the way to the new θ at each update, θ
    itself is exactly as without it, and evaluated_theta gives the average; off, the average stays put."""
    from dataclasses import replace

    from pursuit.control.nac import evaluated_theta

    base = NacConfig()
    averaged = replace(base, actor_average_half_life=4.0)
    gen = torch.Generator().manual_seed(5)
    state = init_nac(base, 2, gen)
    state = replace(state, theta_average=state.theta + 1.0)
    n = state.theta.shape[-1]
    args = (torch.randn(2, 528, generator=gen), torch.randn(2, 2, n, generator=gen), torch.tensor([1.0, -1.0]),
            torch.randn(2, 528, generator=gen), torch.tensor([True, False]))
    plain, avg = (nac_update(cfg, state, *args)[0] for cfg in (base, averaged))
    assert torch.equal(plain.theta, avg.theta)
    assert torch.equal(plain.theta_average, state.theta_average)
    expected = state.theta_average[0] + (1 - 2 ** -0.25) * (avg.theta[0] - state.theta_average[0])
    torch.testing.assert_close(avg.theta_average[0], expected)
    assert torch.equal(avg.theta_average[1], state.theta_average[1])  # not allowed: no update
    assert evaluated_theta(averaged, avg) is avg.theta_average and evaluated_theta(base, avg) is avg.theta


@pytest.mark.parametrize(("n_trials", "temperature"), [(1, 1.0), (3, 1.0), (3, 0.7), (2, 2.3)])
def test_one_backpropagation_gives_both_gradients_bit_for_bit(n_trials, temperature):
    """ψ and ∇H from one back-propagation of the stacked logit gradients equal the two separate ones exactly, at the
    paper's sizes, and ψ (kept for the next step) does not hold the other's memory."""
    from pursuit.control.policy import entropy_gradient, log_prob_and_entropy_gradients

    cfg = ActorConfig(temperature=temperature)
    gen = torch.Generator().manual_seed(5)
    theta = init_actor(cfg, n_trials, gen) + 0.1 * torch.randn(n_trials, 2, 1, generator=gen)
    fwd = actor_forward(cfg, theta, torch.randn(n_trials, 512, generator=gen), torch.randn(n_trials, 16, generator=gen))
    actions = sample_actions(fwd.probs, gen)
    psi, grad = log_prob_and_entropy_gradients(cfg, theta, fwd, actions)
    assert torch.equal(psi, log_prob_gradient(cfg, theta, fwd, actions))
    assert torch.equal(grad, entropy_gradient(cfg, theta, fwd))
    assert psi.untyped_storage().nbytes() == psi.numel() * psi.element_size()


def test_critic_value_of_stacked_states_equals_each_alone():
    cfg = NacConfig()
    st = init_nac(cfg, 3, torch.Generator().manual_seed(0))
    st.critic += torch.randn(st.critic.shape, generator=torch.Generator().manual_seed(1))
    f, f_prev = torch.randn(2, 3, 528, generator=torch.Generator().manual_seed(2))
    both = critic_value(st, torch.stack([f, f_prev]))
    assert torch.equal(both[0], critic_value(st, f)) and torch.equal(both[1], critic_value(st, f_prev))
