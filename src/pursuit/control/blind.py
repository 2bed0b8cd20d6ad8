"""Control, learning on the blind steps of ``visual_dropout``: which parts of θ learn from a step, and from whose
actions (docs/controller.md, "Two roles, one pathway" and "θ learns from the blind steps off-policy")."""

from __future__ import annotations

import torch
from torch import Tensor

from pursuit.control.dark import truncated_importance_weight
from pursuit.control.nac import NacConfig, NacState, entropy_step
from pursuit.control.policy import PROPRIO_LAYERS, ActorForward, ActorLayout, entropy_gradient, log_prob_gradient


def actor_learning(cfg: NacConfig, nac: NacState, fwd: ActorForward, own_fwd: ActorForward, actions: Tensor,
                   blind: Tensor, dark_acts: Tensor, valid: Tensor) -> tuple[Tensor, NacState]:
    """θ's ψ of this step's actions (B, 2, n_params), stored for the next NAC update, and the entropy step.

    Where θ_D acted (``dark_acts``, (B,) bool) ψ := 0, so the advantage fit and the vanilla rule skip those steps;
    with ``blind_off_policy_clip`` > 0 θ learns from them off-policy instead: ψ of θ's own policy
    ``own_fwd`` times the truncated importance weight of control/dark.py, and the entropy step there too.
    ``fwd`` is the acting policy's forward pass (θ's own where θ acted)."""
    psi = learning_pathways(cfg, log_prob_gradient(cfg.actor, nac.theta, fwd, actions), blind)
    off_policy = cfg.blind_off_policy_clip > 0 and bool(dark_acts.any())
    if off_policy:
        weight = truncated_importance_weight(own_fwd.probs, fwd.probs, actions, cfg.blind_off_policy_clip)
        own = learning_pathways(cfg, log_prob_gradient(cfg.actor, nac.theta, own_fwd, actions), blind)
        psi = torch.where(dark_acts[:, None, None], weight[..., None] * own, psi)
    elif dark_acts.any():
        psi = torch.where(dark_acts[:, None, None], torch.zeros_like(psi), psi)
    if cfg.entropy_bonus == 0:
        return psi, nac
    grad = entropy_gradient(cfg.actor, nac.theta, fwd)
    if off_policy:
        grad = torch.where(dark_acts[:, None, None], entropy_gradient(cfg.actor, nac.theta, own_fwd), grad)
    allowed = valid if cfg.blind_off_policy_clip > 0 else valid & ~dark_acts
    return psi, entropy_step(cfg, nac, learning_pathways(cfg, grad, blind), allowed)


def learning_pathways(cfg: NacConfig, grad: Tensor, blind: Tensor) -> Tensor:
    """An actor gradient (B, 2, n_params) with the proprioceptive pathway's entries zeroed on the trials that see
    this step, when ``proprio_learns_blind_only`` (docs/controller.md, "Two roles, one pathway");
    unchanged otherwise."""
    if not cfg.proprio_learns_blind_only:
        return grad
    sighted_proprio = (~blind)[:, None, None] & ActorLayout.of(cfg.actor).mask(PROPRIO_LAYERS).to(grad.device)
    return torch.where(sighted_proprio, torch.zeros_like(grad), grad)
