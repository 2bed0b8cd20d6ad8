"""Control, learning rule: natural actor-critic with advantage parameters (Bhatnagar et al. 2009, Algorithm 3),
applied to the tanh actor of :mod:`pursuit.control.policy` with a linear critic on the 528 features.

One transition (s, a, r, s') per call, batched over B independent trials (docs/model.md §6.3-6.5):

    J  ← (1-η_J) J + η_J r                            average reward
    δ  = r - J + ξ V(s') - V(s)                       TD error (ξ = 0.3, AEC convention)
    v  ← v + α_v δ f(s)                               critic, normalised LMS step α_v = α_v0 / max(E‖f‖², ‖f‖²)
    w  ← w + α_n (δ - ψᵀw) ψ                          advantage fit, α_n = α_n0 / max(E‖ψ‖², ‖ψ‖²)
    θ  ← (1 - α_p λ) θ + α_p w                        actor along the natural gradient, with L2 decay
                                                      (α_p constant, or annealed: :func:`actor_step_now`)

``actor_rule = "expected"`` replaces the last two lines by an advantage model per axis,
Â_k(s, a) = c_k[a] + a·(u_kᵀ f(s)) with a the acceleration in deg/sample², fitted to δ by normalised LMS, and the
actor climbs Σ_a π(a|s) Â(s, a) at every state it acts in (:func:`expected_advantage_logits`; docs/controller.md,
"The expected policy gradient on a learned advantage model").

The two axes form one product policy: ψ = [ψ_pan; ψ_tilt] and ψᵀw sums over both (docs/model.md §11 #10);
``joint_axes = false`` gives each axis its own advantage fit instead. docs/tuning.md §1, §8 measured α_p = 0.1 as
the step that learns (1e-3 does not).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import partial
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from pursuit.config import ConfigError, Validated, param
from pursuit.control.policy import N_AXES, ActorConfig, entropy_logit_gradient, init_actor
from pursuit.world.eye import ACTIONS_DEG, N_ACTIONS


@dataclass(frozen=True, kw_only=True)
class NacConfig(Validated):
    """Step sizes of the natural actor-critic (docs/tuning.md §8 recommended start)."""

    actor: ActorConfig = field(default_factory=ActorConfig)
    actor_step: float = param(0.03, low=0.0, doc="alpha_p (docs/controller.md: 0.03 for the vanilla rule; the natural "
                              "rule learnt with 0.1 in the prototype of docs/tuning.md §1)")
    actor_step_half_life: float = param(0.0, low=0.0, doc="after actor_step_anneal_start actor updates, alpha_p halves "
                                        "every this many more (0: constant, the paper's); the entropy step scales with it")
    actor_step_anneal_start: int = param(0, low=0, doc="actor updates at the constant alpha_p before the half-life starts")
    actor_average_half_life: float = param(0.0, low=0.0, doc="keep an exponential moving average of theta over the "
                                           "actor updates with this half-life, and evaluate it instead of theta (0: "
                                           "none, the paper's); the robot acts on theta while it trains")
    critic_step: float = param(0.05, low=0.0, doc="alpha_v0, divided by max(E|f|^2, |f|^2)")
    advantage_step: float = param(0.01, low=0.0, doc="alpha_n0, divided by max(E|psi|^2, |psi|^2)")
    average_reward_step: float = param(0.01, low=0.0, high=1.0, doc="eta_J")
    discount: float = param(0.3, low=0.0, high=1.0, doc="xi: weight of V(s') in the TD error (AEC code)")
    actor_decay: float = param(0.0, low=0.0, doc="lambda: L2 decay, multiplied by alpha_p (the AEC NAC's 0.01 erased "
                               "the proprioceptive pathway; 0 keeps it)")
    norm_ema_rate: float = param(1e-3, low=0.0, high=1.0, low_open=True, doc="rate of the E|f|^2, E|psi|^2 averages")
    joint_axes: bool = param(True, doc="one advantage fit for the (pan, tilt) product policy")
    actor_rule: Literal["natural", "vanilla", "expected"] = param(
        "vanilla", doc="natural: theta follows the advantage weights w (Bhatnagar et al. Algorithm 3, the paper's "
        "NAC); vanilla: theta follows delta x psi (the plain actor-critic gradient; w is not fitted); expected: theta "
        "follows the gradient of sum_a pi(a|s) A(s,a) for a learned advantage model A, at every state it acts in")
    action_model_step: float = param(0.1, low=0.0, doc="alpha_q0 of the expected rule's advantage model "
                                     "A_k(s,a) = c_k[a] + a u_k.f(s), divided by max(E|x|^2, |x|^2)")
    td_normalise: bool = param(False, doc="the actor's step uses delta / sqrt(E[delta^2]) (running, rate norm_ema_rate): "
                               "the same step size whatever the reward's scale (e.g. hand against plane sessions)")
    entropy_bonus: float = param(0.05, low=0.0, doc="beta: the actor also climbs beta x the policy entropy's gradient "
                                 "(times alpha_p) at each state it acts in; 0 is the paper's NAC")
    entropy_half_life: float = param(25_000.0, low=0.0, doc="the bonus halves every this many actor updates (0: constant), "
                                     "so the policy explores early and sharpens late")
    visual_dropout: float = param(0.0, low=0.0, high=1.0, doc="probability per training step that the actor acts on "
                                  "phi_v := 0, its expected value, as in the proprioception-only test (the critic "
                                  "still sees phi_v): trains the proprioceptive pathway to act alone; 0 is the paper's")
    proprio_learns_blind_only: bool = param(False, doc="the proprioceptive pathway (W3, b3, W4, b4, W5) learns only "
                                            "from blind steps (visual_dropout), so it is trained as the whole "
                                            "controller and the visual pathway as its complement; false is the paper's")
    dark_policy_step: float = param(0.0, low=0.0, doc="distil a policy for the dark with parameters of its own (Eq. 10 "
                                    "with phi_v := 0) from the sighted actor by SGD at this step, and test "
                                    "proprioception alone with it (control/dark.py); 0: the paper's, Eq. 10's one set "
                                    "of parameters acts in the dark")
    dark_policy_drives_blind: bool = param(False, doc="on the blind steps of visual_dropout the policy for the dark acts "
                                           "(it learns on the states it reaches itself, as in the dark test) and "
                                           "theta does not learn from them; false: theta acts on every step")
    blind_off_policy_clip: float = param(0.0, low=0.0, doc="with dark_policy_drives_blind, theta also learns from the "
                                         "blind steps that the policy for the dark drove, off-policy: its psi times "
                                         "the per-axis importance weight pi_theta / pi_dark, truncated at this value "
                                         "(control/dark.py); 0: theta does not learn from them")

    def _check(self) -> None:
        if self.blind_off_policy_clip > 0 and not self.dark_policy_drives_blind:
            raise ConfigError("blind_off_policy_clip > 0 needs dark_policy_drives_blind = true: only then are there "
                              "steps that another policy drove for theta to learn from off-policy")
        if self.dark_policy_drives_blind and (self.dark_policy_step == 0 or self.visual_dropout == 0):
            raise ConfigError("dark_policy_drives_blind = true needs dark_policy_step > 0 (a policy for the dark that "
                              "learns) and visual_dropout > 0 (blind steps for it to drive)")
        if self.proprio_learns_blind_only and self.visual_dropout == 0:
            raise ConfigError("proprio_learns_blind_only = true needs visual_dropout > 0: with no blind steps the "
                              "proprioceptive pathway would never learn")


@dataclass
class NacState:
    """Everything the controller learns (B trials). Plain tensors only, so it checkpoints with weights_only."""

    theta: Tensor  # (B, 2, n_params) actor
    advantage: Tensor  # (B, 2, n_params) w
    critic: Tensor  # (B, n_features + 1) v with the bias last
    average_reward: Tensor  # (B,) J
    feature_sq_ema: Tensor  # (B,) E‖f‖²
    psi_sq_ema: Tensor  # (B,) E‖ψ‖²
    n_updates: Tensor  # (B,) int64
    td_sq_ema: Tensor  # (B,) E[δ²] for ``td_normalise``
    theta_average: Tensor  # (B, 2, n_params) the moving average of θ (``actor_average_half_life``); θ when off
    dark_theta: Tensor  # (B, 2, n_params) the policy for the dark (``dark_policy_step``); its initial θ when off
    action_model: Tensor  # (B, 2, n_features + 11) [u_k; c_k] of the expected rule's advantage model; 0 when off
    action_sq_ema: Tensor  # (B,) E‖x‖² of the advantage model's inputs


def init_nac(cfg: NacConfig, n_trials: int, gen: torch.Generator, device="cpu") -> NacState:
    """Actor by :func:`init_actor`, critic and advantage weights at zero."""
    theta = init_actor(cfg.actor, n_trials, gen, device)
    n_features = cfg.actor.n_visual + cfg.actor.n_proprio
    zeros = torch.zeros(n_trials, device=device)
    return NacState(
        theta=theta,
        advantage=torch.zeros_like(theta),
        critic=torch.zeros(n_trials, n_features + 1, device=device),
        average_reward=zeros.clone(),
        feature_sq_ema=zeros.clone(),
        psi_sq_ema=zeros.clone(),
        n_updates=torch.zeros(n_trials, dtype=torch.int64, device=device),
        td_sq_ema=zeros.clone(),
        theta_average=theta.clone(),
        dark_theta=theta.clone(),
        action_model=torch.zeros(n_trials, N_AXES, n_features + N_ACTIONS, device=device),
        action_sq_ema=zeros.clone(),
    )


def actor_step_now(cfg: NacConfig, n_updates: Tensor) -> Tensor:
    """α_p after ``n_updates`` (B,) actor updates: constant, or halving every ``actor_step_half_life`` updates once
    ``actor_step_anneal_start`` have been made (docs/controller.md, "An annealed actor step, an averaged actor").
    Returns (B,)."""
    n = n_updates.to(torch.get_default_dtype())
    step = torch.full_like(n, cfg.actor_step)
    if cfg.actor_step_half_life > 0:
        step = step * torch.exp2(-(n - cfg.actor_step_anneal_start).clamp_min(0) / cfg.actor_step_half_life)
    return step


def critic_value(state: NacState, features: Tensor) -> Tensor:
    """V(s) = vᵀf + v0. features: (..., B, 528) -> (..., B,), e.g. two states stacked along a leading axis."""
    return (state.critic[:, :-1] * features).sum(-1) + state.critic[:, -1]


def _ema_rate(cfg: NacConfig, n: Tensor, dtype: torch.dtype) -> Tensor:
    """Rate (B,) of the E‖f‖², E‖ψ‖², E[δ²] averages after ``n`` (B,) updates: an exact running mean for the first
    1/rate samples, then an EMA (docs/tuning.md §6 item 2: avoids early blow-ups)."""
    return (n + 1).to(dtype).reciprocal().clamp_min(cfg.norm_ema_rate)


def _ema(ema: Tensor, value: Tensor, rate: Tensor) -> Tensor:
    """One step of a running average at ``rate`` (:func:`_ema_rate`)."""
    return ema + rate * (value - ema)


def nac_update(
    cfg: NacConfig,
    state: NacState,
    features_prev: Tensor,
    psi_prev: Tensor,
    reward: Tensor,
    features: Tensor,
    allowed: Tensor,
    actions_prev: Tensor | None = None,
) -> tuple[NacState, dict[str, Tensor]]:
    """One NAC step for the transition (s_prev, a_prev, reward, s).

    Args:
        features_prev: (B, 528) f(s_prev); psi_prev: (B, 2, n_params) ψ of the action taken in s_prev.
        reward: (B,) r for that action; features: (B, 528) f(s).
        allowed: (B,) bool; False skips the update (first step after a reset: the frames are unrelated).
        actions_prev: (B, 2) int64 a_prev, needed by the expected rule's advantage model.

    Returns:
        The new state and diagnostics (δ, ‖w‖) per trial.
    """
    n = state.n_updates
    rate = _ema_rate(cfg, n, features.dtype)  # every running average shares it (all float32, as the features)
    f_sq = (features_prev**2).sum(-1) + 1.0  # +1: the bias input
    f_ema = _ema(state.feature_sq_ema, f_sq, rate)
    avg = state.average_reward + cfg.average_reward_step * (reward - state.average_reward)
    value, value_prev = critic_value(state, torch.stack([features, features_prev]))  # one pass, the same sums
    delta = reward - avg + cfg.discount * value - value_prev
    alpha_v = cfg.critic_step / torch.maximum(f_ema, f_sq)
    f_aug = torch.cat([features_prev, torch.ones_like(features_prev[:, :1])], dim=-1)
    critic = state.critic + (alpha_v * delta)[:, None] * f_aug
    td_sq = _ema(state.td_sq_ema, delta.square(), rate)
    actor_delta = delta / td_sq.sqrt().clamp_min(1e-6) if cfg.td_normalise else delta
    rule = _actor_rule_step(cfg, state, features_prev, psi_prev, actions_prev, actor_delta, rate)
    alpha_p = actor_step_now(cfg, n).to(state.theta.dtype)[:, None, None]
    # without decay (the default) the factor is exactly 1: θ as it is, one pass fewer
    kept_theta = (1 - alpha_p * cfg.actor_decay) * state.theta if cfg.actor_decay else state.theta
    theta = kept_theta + alpha_p * rule.ascent
    keep = allowed.to(torch.bool)
    kept = partial(_kept, keep, bool(keep.all()))
    theta_average = state.theta_average if cfg.actor_average_half_life <= 0 else torch.lerp(
        state.theta_average, theta, 1.0 - 2.0 ** (-1.0 / cfg.actor_average_half_life))
    new = replace(state,  # dark_theta, the policy for the dark, is kept: control/dark.py updates it
        theta=kept(theta, state.theta),
        advantage=kept(rule.advantage, state.advantage),
        critic=kept(critic, state.critic),
        average_reward=kept(avg, state.average_reward),
        feature_sq_ema=kept(f_ema, state.feature_sq_ema),
        psi_sq_ema=kept(rule.psi_sq_ema, state.psi_sq_ema),
        n_updates=n + keep.to(n.dtype),
        td_sq_ema=kept(td_sq, state.td_sq_ema),
        theta_average=kept(theta_average, state.theta_average),
        action_model=kept(rule.action_model, state.action_model),
        action_sq_ema=kept(rule.action_sq_ema, state.action_sq_ema),
    )
    residual = torch.where(keep, delta - rule.fit, torch.zeros_like(delta))
    return new, {"td_error": torch.where(keep, delta, torch.zeros_like(delta)),
                 "advantage_norm": rule.advantage.norm(dim=(-2, -1)), "advantage_residual_sq": residual.square()}


class _RuleStep(NamedTuple):
    advantage: Tensor  # (B, 2, n_params) w after the step
    ascent: Tensor | float  # what θ climbs now, times α_p: w (natural), δψ (vanilla), nothing (expected)
    psi_sq_ema: Tensor  # (B,) E‖ψ‖² (unchanged by the expected rule, whose ψ is not stored)
    action_model: Tensor  # (B, 2, n_features + 11) the expected rule's advantage model after the step
    action_sq_ema: Tensor  # (B,)
    fit: Tensor  # (B,) the advantage fit of (s_prev, a_prev) before the step, against which δ's residual is logged


def _actor_rule_step(cfg: NacConfig, state: NacState, features_prev: Tensor, psi_prev: Tensor,
                     actions_prev: Tensor | None, actor_delta: Tensor, rate: Tensor) -> _RuleStep:
    """The actor rule's part of :func:`nac_update`: the advantage fit (ψᵀw, or the expected rule's model) and what θ
    climbs at this update. ``rate`` (B,) is the averages' rate (:func:`_ema_rate`)."""
    if cfg.actor_rule == "expected":  # the model learns here; θ climbs it at the states it acts in (control/blind.py)
        model, model_ema, model_fit = _fit_action_model(cfg, state, features_prev, actions_prev, actor_delta, rate)
        return _RuleStep(state.advantage, 0.0, state.psi_sq_ema, model, model_ema, model_fit[:, 0])
    psi_sq = (psi_prev**2).sum((-2, -1))
    psi_ema = _ema(state.psi_sq_ema, psi_sq, rate)
    fit = (psi_prev * state.advantage).sum(-1)  # (B, 2)
    if cfg.joint_axes:
        fit = fit.sum(-1, keepdim=True).expand(-1, N_AXES)
    fit_logged = fit[:, 0] if cfg.joint_axes else fit.mean(-1)
    if cfg.actor_rule == "natural":
        alpha_n = cfg.advantage_step / torch.maximum(psi_ema, psi_sq).clamp_min(1e-12)
        advantage = state.advantage + (alpha_n[:, None] * (actor_delta[:, None] - fit))[..., None] * psi_prev
        return _RuleStep(advantage, advantage, psi_ema, state.action_model, state.action_sq_ema, fit_logged)
    # vanilla: the stochastic policy gradient δ·ψ, with the TD error as the advantage estimate
    return _RuleStep(state.advantage, actor_delta[:, None, None] * psi_prev, psi_ema, state.action_model,
                     state.action_sq_ema, fit_logged)


def _fit_action_model(cfg: NacConfig, state: NacState, features_prev: Tensor, actions_prev: Tensor | None,
                      target: Tensor, rate: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """One normalised LMS step of the advantage model towards ``target`` (B,), the TD error of (s_prev, a_prev):
    [u; c] ← [u; c] + α_q (δ − Σ_k x_kᵀ[u_k; c_k]) x, α_q = α_q0 / max(E‖x‖², ‖x‖²), x = x(s_prev, a_prev) of
    :func:`action_model_inputs` (both axes at once: δ is fitted by the sum of the two axes' advantages).
    ``rate`` (B,): the running averages' rate (:func:`_ema_rate`). Returns the new model (B, 2, n_features + 11),
    E‖x‖² (B,) and the fit before the step, Â(s_prev, a_prev) (B, 2)."""
    if actions_prev is None:
        raise ValueError("actor_rule = 'expected' needs actions_prev, the actions taken in s_prev")
    x = action_model_inputs(features_prev, actions_prev)
    x_sq = x.square().sum((-2, -1))
    x_ema = _ema(state.action_sq_ema, x_sq, rate)
    fit = (x * state.action_model).sum((-2, -1))
    alpha_q = cfg.action_model_step / torch.maximum(x_ema, x_sq)
    model = state.action_model + (alpha_q * (target - fit))[:, None, None] * x
    return model, x_ema, fit[:, None].expand(-1, N_AXES)


def _kept(keep: Tensor, every: bool, updated: Tensor, old: Tensor) -> Tensor:
    """``updated`` for the trials in ``keep`` (B,), ``old`` for the others; without a copy when ``every`` trial is
    kept (the usual step: no torch.where pass over the (B, 2, n_params) tensors)."""
    return updated if every else torch.where(keep.view(-1, *([1] * (old.dim() - 1))), updated, old)


def action_model_inputs(features: Tensor, actions: Tensor) -> Tensor:
    """The advantage model's inputs x_k(s, a_k) = [a_k f(s); onehot(a_k)] per axis, so that Â_k = x_kᵀ[u_k; c_k].

    Args:
        features: (B, n_features) f(s); actions: (B, 2) int64 action indices.

    Returns:
        (B, 2, n_features + 11).
    """
    acceleration = torch.tensor(ACTIONS_DEG, dtype=features.dtype, device=features.device)[actions]
    onehot = torch.nn.functional.one_hot(actions, N_ACTIONS).to(features.dtype)
    return torch.cat([acceleration[..., None] * features[:, None, :], onehot], dim=-1)


def action_advantages(state: NacState, features: Tensor) -> Tensor:
    """Â_k(s, a) = c_k[a] + a·(u_kᵀ f(s)) for every action a of each axis. features: (B, n_features) -> (B, 2, 11).

    Linear in the acceleration a for a given state because a changes the next retinal slip by −a (Eq. 1); the
    per-action offsets c_k carry what the state does not (e.g. the cost of a large acceleration)."""
    n_features = features.shape[-1]
    slope = (state.action_model[..., :n_features] * features[:, None, :]).sum(-1)  # (B, 2)
    accelerations = torch.tensor(ACTIONS_DEG, dtype=features.dtype, device=features.device)
    return state.action_model[..., n_features:] + slope[..., None] * accelerations


def expected_advantage_logits(cfg: NacConfig, state: NacState, probs: Tensor, features: Tensor) -> Tensor:
    """The logit gradient of Σ_a π_k(a|s) Â_k(s, a), plus β × that of the entropy: dz (B, 2, 11) for
    :func:`pursuit.control.policy.backprop_logits`, so that the expected rule's actor step and its entropy step are
    one back-propagation. ∂/∂z_i Σ_a π_a Â_a = π_i (Â_i − Σ_a π_a Â_a) / τ (the all-actions policy gradient: every
    action's estimated advantage, not only the sampled one's noisy TD error).

    Args:
        probs: (B, 2, 11) θ's own policy at s; features: (B, n_features) f(s).
    """
    advantages = action_advantages(state, features)
    dz = probs * (advantages - (probs * advantages).sum(-1, keepdim=True))
    if cfg.entropy_bonus > 0:
        dz = dz + entropy_bonus_now(cfg, state)[:, None, None] * entropy_logit_gradient(probs)
    return dz / cfg.actor.temperature


def evaluated_theta(cfg: NacConfig, state: NacState) -> Tensor:
    """The actor that ``pursuit evaluate`` tests: the moving average of θ with ``actor_average_half_life`` > 0
    (docs/controller.md, "An annealed actor step, an averaged actor"), else θ. (B, 2, n_params)."""
    return state.theta_average if cfg.actor_average_half_life > 0 else state.theta


def entropy_step(cfg: NacConfig, state: NacState, entropy_grad: Tensor, allowed: Tensor) -> NacState:
    """θ ← θ + α_p β ∇_θ H(π(·|s)) for the trials in ``allowed`` (B,): keeps the policy exploring while the
    state-dependent part of the advantage is still being learnt (docs/controller.md).

    Args:
        entropy_grad: (B, 2, n_params) from :func:`pursuit.control.policy.entropy_gradient` at the current state.
    """
    bonus = entropy_bonus_now(cfg, state)
    scale = actor_step_now(cfg, state.n_updates).to(bonus.dtype) * bonus * allowed.to(state.theta.dtype)
    return replace(state, theta=state.theta + scale[:, None, None] * entropy_grad)


def entropy_bonus_now(cfg: NacConfig, state: NacState) -> Tensor:
    """β after the state's actor updates (B,): constant, or halving every ``entropy_half_life`` updates."""
    bonus = torch.full_like(state.average_reward, cfg.entropy_bonus)
    if cfg.entropy_half_life > 0:
        bonus = bonus * torch.exp2(-state.n_updates.to(bonus.dtype) / cfg.entropy_half_life)
    return bonus
