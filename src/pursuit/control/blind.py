"""Control, learning on the blind steps of ``visual_dropout``: which parts of θ learn from a step, and from whose
actions (docs/controller.md, "Two roles, one pathway" and "θ learns from the blind steps off-policy")."""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor

from pursuit.control.dark import truncated_importance_weight
from pursuit.control.nac import NacConfig, NacState, actor_step_now, entropy_step, expected_advantage_logits
from pursuit.control.policy import (
    PROPRIO_LAYERS,
    ActorForward,
    ActorLayout,
    backprop_logits,
    entropy_gradient,
    log_prob_and_entropy_gradients,
    log_prob_gradient,
)


def actor_learning(cfg: NacConfig, nac: NacState, fwd: ActorForward, own_fwd: ActorForward, actions: Tensor,
                   blind: Tensor, dark_acts: Tensor, valid: Tensor, features: Tensor) -> tuple[Tensor, NacState]:
    """θ's ψ of this step's actions (B, 2, n_params), stored for the next NAC update, and the entropy step.

    Where θ_D acted (``dark_acts``, (B,) bool) ψ := 0, so the advantage fit and the vanilla rule skip those steps;
    with ``blind_off_policy_clip`` > 0 θ learns from them off-policy instead: ψ of θ's own policy
    ``own_fwd`` times the truncated importance weight of control/dark.py, and the entropy step there too.
    ``fwd`` is the acting policy's forward pass (θ's own where θ acted). The expected rule takes its whole actor
    step here instead (:func:`expected_step`); ``features`` (B, n_features) is f(s) as the critic sees it."""
    if cfg.actor_rule == "expected":
        return torch.zeros_like(nac.theta), expected_step(cfg, nac, own_fwd, features, blind, valid)
    if cfg.entropy_bonus > 0:  # ψ and the entropy's gradient of the same forward pass: one back-propagation
        log_prob_grad, grad = log_prob_and_entropy_gradients(cfg.actor, nac.theta, fwd, actions)
    else:
        log_prob_grad, grad = log_prob_gradient(cfg.actor, nac.theta, fwd, actions), None
    psi = learning_pathways(cfg, log_prob_grad, blind)
    off_policy = cfg.blind_off_policy_clip > 0 and bool(dark_acts.any())
    if off_policy:
        weight = truncated_importance_weight(own_fwd.probs, fwd.probs, actions, cfg.blind_off_policy_clip)
        own = learning_pathways(cfg, log_prob_gradient(cfg.actor, nac.theta, own_fwd, actions), blind)
        psi = torch.where(dark_acts[:, None, None], weight[..., None] * own, psi)
    elif dark_acts.any():
        psi = torch.where(dark_acts[:, None, None], torch.zeros_like(psi), psi)
    if grad is None:
        return psi, nac
    if off_policy:
        grad = torch.where(dark_acts[:, None, None], entropy_gradient(cfg.actor, nac.theta, own_fwd), grad)
    allowed = valid if cfg.blind_off_policy_clip > 0 else valid & ~dark_acts
    return psi, entropy_step(cfg, nac, learning_pathways(cfg, grad, blind), allowed)


def expected_step(cfg: NacConfig, nac: NacState, own_fwd: ActorForward, features: Tensor, blind: Tensor,
                  valid: Tensor) -> NacState:
    """θ ← θ + α_p ∇_θ [Σ_a π(a|s) Â(s, a) + β H(π(·|s))] on the trials in ``valid`` (B,), with θ's own policy at s
    (``own_fwd``: on a blind step the policy that sees φ̃_v = 0, while Â sees the real f(s)). The gradient does not
    depend on which action was taken, so the steps that the policy for the dark drove teach θ as well, with no
    importance weight. docs/controller.md, "The expected policy gradient on a learned advantage model"."""
    dz = expected_advantage_logits(cfg, nac, own_fwd.probs, features)
    grad = learning_pathways(cfg, backprop_logits(cfg.actor, nac.theta, own_fwd, dz), blind)
    scale = actor_step_now(cfg, nac.n_updates).to(grad.dtype) * valid.to(grad.dtype)
    return replace(nac, theta=nac.theta + scale[:, None, None] * grad)


def learning_pathways(cfg: NacConfig, grad: Tensor, blind: Tensor) -> Tensor:
    """An actor gradient (B, 2, n_params) with the proprioceptive pathway's entries zeroed on the trials that see
    this step, when ``proprio_learns_blind_only`` (docs/controller.md, "Two roles, one pathway");
    unchanged otherwise."""
    if not cfg.proprio_learns_blind_only:
        return grad
    sighted_proprio = (~blind)[:, None, None] & ActorLayout.of(cfg.actor).mask(PROPRIO_LAYERS).to(grad.device)
    return torch.where(sighted_proprio, torch.zeros_like(grad), grad)
