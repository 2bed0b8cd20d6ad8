"""The policy for the dark (control/dark.py): its step climbs the soft-target log-likelihood and converges to the
teacher where the teacher is representable."""

from dataclasses import replace

import torch

from pursuit.control.dark import dark_forward, distil_step, distillation_kl
from pursuit.control.nac import NacConfig, init_nac
from pursuit.control.policy import ActorConfig, actor_forward

SMALL = ActorConfig(n_visual=6, n_proprio=4, n_hidden_visual=5, n_hidden_proprio=3, output_init_scale=1.0)
CFG = NacConfig(actor=SMALL, dark_policy_step=0.5)


def test_the_distillation_step_is_the_gradient_of_the_soft_cross_entropy():
    """θ_D moves by α_D ∇ Σ_a π_T(a) log π_D(a | 0, φ_p), as autograd computes it, on the allowed trials only."""
    gen = torch.Generator().manual_seed(0)
    state = init_nac(CFG, 3, gen)
    state = replace(state, dark_theta=state.dark_theta + 0.3 * torch.randn(state.dark_theta.shape, generator=gen))
    phi_p = torch.randn(3, SMALL.n_proprio, generator=gen)
    teacher = torch.softmax(torch.randn(3, 2, 11, generator=gen), -1)
    allowed = torch.tensor([True, False, True])
    new = distil_step(CFG, state, dark_forward(CFG, state, phi_p), teacher, allowed)

    theta = state.dark_theta.clone().requires_grad_(True)
    probs = actor_forward(SMALL, theta, torch.zeros(3, SMALL.n_visual), phi_p).probs
    (teacher * probs.log()).sum().backward()
    expected = state.dark_theta + CFG.dark_policy_step * allowed[:, None, None] * theta.grad
    torch.testing.assert_close(new.dark_theta, expected)
    assert torch.equal(new.dark_theta[1], state.dark_theta[1])
    assert torch.equal(new.theta, state.theta)  # the acting actor is untouched


def test_the_dark_policy_converges_to_a_teacher_that_sees_only_proprioception():
    """A teacher whose policy depends on φ_p alone is representable with φ̃_v := 0: repeated steps on a set of
    states bring the KL down by more than 90 %."""
    gen = torch.Generator().manual_seed(1)
    teacher_theta = init_nac(CFG, 1, gen).theta * 4.0  # a sharp teacher, far from the student's start
    phi_p = torch.randn(64, SMALL.n_proprio, generator=gen)
    blind = torch.zeros(64, SMALL.n_visual)
    teacher = actor_forward(SMALL, teacher_theta.expand(64, -1, -1), blind, phi_p).probs
    state = init_nac(CFG, 1, torch.Generator().manual_seed(2))
    state = replace(state, dark_theta=state.dark_theta.expand(64, -1, -1).clone())  # one copy per state

    def kl(st):
        shared = replace(st, dark_theta=st.dark_theta.mean(0, keepdim=True).expand(64, -1, -1))
        return float(distillation_kl(teacher, dark_forward(CFG, shared, phi_p).probs).mean())

    start = kl(state)
    for _ in range(800):  # one SGD step on all 64 states at once: the mean of their gradients
        st = distil_step(CFG, state, dark_forward(CFG, state, phi_p), teacher, torch.ones(64, dtype=torch.bool))
        state = replace(st, dark_theta=st.dark_theta.mean(0, keepdim=True).expand(64, -1, -1).clone())
    assert start > 0.1
    assert kl(state) < 0.1 * start


def test_the_teacher_is_the_tested_actor_on_the_real_features_whether_reused_or_computed():
    """The acting pass is reused as the teacher only when it is the tested actor's on the real φ̃_v; otherwise (a
    blind trial, or θ̄ tested) the teacher is computed, and both give the tested actor's probabilities."""
    from pursuit.control.dark import teacher_and_dark_forward

    gen = torch.Generator().manual_seed(3)
    state = init_nac(CFG, 2, gen)
    state = replace(state, theta_average=state.theta + 0.2 * torch.randn(state.theta.shape, generator=gen))
    phi_v, phi_p = torch.randn(2, SMALL.n_visual, generator=gen), torch.randn(2, SMALL.n_proprio, generator=gen)
    sighted = actor_forward(SMALL, state.theta, phi_v, phi_p)
    expected = {"theta": sighted.probs, "theta_average": actor_forward(SMALL, state.theta_average, phi_v, phi_p).probs}
    for cfg, tested in ((CFG, "theta"), (replace(CFG, actor_average_half_life=5.0), "theta_average")):
        for blind in (torch.tensor([False, False]), torch.tensor([True, False])):
            acting_fwd = sighted if not blind.any() else actor_forward(SMALL, state.theta, phi_v * ~blind[:, None], phi_p)
            teacher, dark = teacher_and_dark_forward(cfg, state, state.theta, acting_fwd, phi_v, phi_p, blind)
            torch.testing.assert_close(teacher, expected[tested])
            torch.testing.assert_close(dark.probs, dark_forward(cfg, state, phi_p).probs)
