"""θ learning off-policy from the blind steps that the policy for the dark drove (``blind_off_policy_clip``)."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st_

from pursuit.config import ConfigError
from pursuit.control.dark import dark_forward, truncated_importance_weight
from pursuit.control.policy import actor_forward, log_prob_gradient
from pursuit.learn.loop import init_learner, learner_step

from .test_train_evaluate import short_config


@settings(max_examples=30, deadline=None)
@given(st_.integers(0, 2**31 - 1), st_.floats(0.1, 10.0))
def test_the_importance_weight_is_the_ratio_of_the_chosen_actions_truncated_at_the_clip(seed, clip):
    gen = torch.Generator().manual_seed(seed)
    target, behaviour = torch.rand(3, 2, 11, generator=gen).softmax(-1), torch.rand(3, 2, 11, generator=gen).softmax(-1)
    actions = torch.randint(0, 11, (3, 2), generator=gen)
    weight = truncated_importance_weight(target, behaviour, actions, clip)
    rows, axes = np.meshgrid(range(3), range(2), indexing="ij")
    ratio = target[rows, axes, actions] / behaviour[rows, axes, actions]
    torch.testing.assert_close(weight, torch.minimum(ratio, torch.tensor(clip)))
    assert bool((weight <= clip + 1e-6).all()) and bool((weight > 0).all())


def test_theta_learns_from_the_blind_steps_with_the_weighted_psi_of_its_own_policy(monkeypatch):
    """Every step blind and driven by θ_D: the actions are still θ_D's, and the ψ stored for the next update is the
    truncated importance weight times θ's own ∇ log π(a | φ̃_v = 0); with the clip at 0, ψ = 0 as before."""
    import pursuit.learn.loop as loop

    real = loop.feat.normalise  # past the warm-up, where φ̃_v is 0 and the teacher equals the dark policy
    monkeypatch.setattr(loop.feat, "normalise", lambda vcfg, norm, phi_v: real(vcfg, norm, phi_v) + phi_v / 10)
    lcfg = short_config().learner
    cfg = replace(lcfg, controller=replace(lcfg.controller, dark_policy_step=0.05, visual_dropout=1.0,
                                           dark_policy_drives_blind=True, blind_off_policy_clip=2.0))
    windows = torch.rand(1, 2, 55, 55, generator=torch.Generator().manual_seed(1))
    st, gen = init_learner(cfg, 0), torch.Generator().manual_seed(2)
    st = replace(st, nac=replace(st.nac, dark_theta=st.nac.dark_theta * 3))  # θ_D and θ act differently
    for _ in range(3):
        before = st
        decision, st = learner_step(cfg, st, windows, torch.randn(1, 16, generator=gen), torch.tensor([False]))
    phi_p = st.features_prev[:, lcfg.controller.actor.n_visual:]
    behaviour = dark_forward(cfg.controller, before.nac, phi_p)
    torch.testing.assert_close(decision.probs, behaviour.probs)  # θ_D still acts
    blind_phi_v = torch.zeros(1, lcfg.controller.actor.n_visual)
    own = actor_forward(cfg.controller.actor, before.nac.theta, blind_phi_v, phi_p)
    actions = torch.from_numpy(decision.actions)
    weight = truncated_importance_weight(own.probs, behaviour.probs, actions, 2.0)
    expected = weight[..., None] * log_prob_gradient(cfg.controller.actor, before.nac.theta, own, actions)
    torch.testing.assert_close(st.psi_prev, expected)
    assert not torch.equal(st.nac.theta, before.nac.theta)  # the δψ of the last step and the entropy step
    torch.testing.assert_close(decision.diagnostics["theta_entropy"],
                               -(own.probs * own.probs.log()).sum(-1).mean(-1))
    with pytest.raises(ConfigError, match="blind_off_policy_clip"):
        replace(cfg.controller, dark_policy_drives_blind=False)


def test_the_shared_actor_of_a_run_whose_theta_learnt_off_policy_is_a_valid_config():
    """The references and ``--shared-actor-in-the-dark`` test θ without θ_D: every option that needs θ_D is off."""
    from pursuit.learn.evaluate import without_dark_policy

    lcfg = short_config().learner
    run = replace(lcfg, controller=replace(lcfg.controller, visual_dropout=0.5, dark_policy_step=0.003,
                                           dark_policy_drives_blind=True, blind_off_policy_clip=1.0))
    shared = without_dark_policy(run)
    assert shared.controller == replace(lcfg.controller, visual_dropout=0.5)
