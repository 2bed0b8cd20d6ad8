"""Control, the policy for the dark: an option beside Eq. 10 (``controller.dark_policy_step`` > 0; docs/controller.md,
"A policy for the dark with parameters of its own").

Eq. 10 acts in the light and in the dark with one set of parameters; in the dark (φ̃_v := 0) its visual pathway
still adds the constant W2ᵀ tanh(b1), which the measurements in docs/controller.md name as what holds the dark
policy still. This option keeps a second network of the same form, θ_D, for the dark, and distils it online from
the robot's own sighted behaviour, with no ground truth:

    θ_D ← θ_D + α_D ∇_θD Σ_a π(a | φ̃_v, φ_p; θ_T) log π(a | 0, φ_p; θ_D)        (soft-target cross-entropy)

at every training step in which the robot acts. The teacher θ_T is the actor that evaluations test
(:func:`pursuit.control.nac.evaluated_theta`: θ̄ or θ) on the step's real φ̃_v, so the blind steps of
``visual_dropout`` teach too. By default θ_D never acts while training: θ, the critic and the world are exactly what
they are without it. With ``dark_policy_drives_blind`` it acts on the blind steps instead of θ, so that it learns
on the states its own actions lead to (learn/loop.py). The proprioception-only test acts with θ_D. Its offline
counterpart is the ``distilled_proprio`` reference (:mod:`pursuit.learn.references`), the same network fitted by
Adam to the same teacher.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor

from pursuit.control.nac import NacConfig, NacState, evaluated_theta
from pursuit.control.policy import ActorForward, actor_forward, backprop_logits


def dark_forward(cfg: NacConfig, state: NacState, phi_p: Tensor) -> ActorForward:
    """The dark policy's forward pass (Eq. 9-10 with φ̃_v := 0) on ``phi_p`` (B, n_proprio); probs (B, 2, 11)."""
    blind = torch.zeros(len(phi_p), cfg.actor.n_visual, dtype=phi_p.dtype, device=phi_p.device)
    return actor_forward(cfg.actor, state.dark_theta, blind, phi_p)


def teacher_and_dark_forward(cfg: NacConfig, state: NacState, acting: Tensor, acting_fwd: ActorForward, phi_v: Tensor,
                             phi_p: Tensor, blind: Tensor) -> tuple[Tensor, ActorForward]:
    """The teacher's probabilities (B, 2, 11), the tested actor on the real ``phi_v`` (B, n_visual), and
    :func:`dark_forward`, for one training step.

    Args:
        acting, acting_fwd: the parameters (B, 2, n_params) that chose this step's actions and their forward pass;
            it is the teacher's own when those are the tested actor's and no trial was blind, and is then reused.
        blind: (B,) bool, the trials whose actor saw φ̃_v := 0 this step.
    """
    tested = evaluated_theta(cfg, state)
    if tested is acting and not blind.any():
        teacher = acting_fwd.probs
    else:
        teacher = actor_forward(cfg.actor, tested, phi_v, phi_p).probs
    return teacher, dark_forward(cfg, state, phi_p)


def distillation_kl(teacher: Tensor, student: Tensor) -> Tensor:
    """KL(teacher ‖ student) in nats per trial (B,), the mean over the two axes of (B, 2, 11) probabilities."""
    t = teacher.clamp_min(1e-12)
    return (teacher * (t.log() - student.clamp_min(1e-12).log())).sum(-1).mean(-1)


def distil_step(cfg: NacConfig, state: NacState, fwd: ActorForward, teacher: Tensor, allowed: Tensor) -> NacState:
    """One SGD step of θ_D towards the teacher's probabilities (B, 2, 11) for the trials in ``allowed`` (B,) bool.

    Args:
        fwd: :func:`dark_forward` of ``state`` at this step.
    """
    grad = backprop_logits(cfg.actor, state.dark_theta, fwd, (teacher - fwd.probs) / cfg.actor.temperature)
    step = cfg.dark_policy_step * allowed.to(grad.dtype)
    return replace(state, dark_theta=state.dark_theta + step[:, None, None] * grad)


def truncated_importance_weight(target: Tensor, behaviour: Tensor, actions: Tensor, clip: float) -> Tensor:
    """Per-axis importance weights min(c, π_θ(a_k | s) / π_θD(a_k | s)) (B, 2) of the actions (B, 2) int64 that θ_D
    chose, from θ's ``target`` and θ_D's ``behaviour`` probabilities (B, 2, 11) (``controller.blind_off_policy_clip``
    = c; docs/controller.md, "θ learns from the blind steps off-policy"). Truncation at c bounds the variance, as in
    Retrace and V-trace (Munos et al. 2016, Espeholt et al. 2018), at the price of a bias towards the behaviour's
    value; per axis, not the joint ratio of the product policy, for the same reason."""
    index = actions[..., None]
    ratio = target.gather(-1, index).squeeze(-1) / behaviour.gather(-1, index).squeeze(-1).clamp_min(1e-12)
    return ratio.clamp_max(clip)
