"""Learn layer, the training loop: the robot behaves, and the encoder and the controller co-adapt online.

One iteration (ALGORITHMS.md §0): observe (render + senses) -> normalise proprioception -> encode (stage 1,
reward, predictor, stage 2) -> normalise φ_v -> natural actor-critic update for the previous action -> choose
the next eye acceleration -> the world moves. Read :func:`train` top to bottom.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from pursuit.config import Validated, param
from pursuit.control.nac import NacConfig, NacState, init_nac, nac_update
from pursuit.control.policy import actor_forward, entropy, log_prob_gradient, sample_actions
from pursuit.encoder import features as feat
from pursuit.encoder import stage2 as s2
from pursuit.encoder.pathway import (
    EncoderConfig,
    EncoderState,
    encode_step,
    encoder_report,
    init_encoder,
    reset_streams,
)
from pursuit.rng import torch_stream
from pursuit.world.eye import N_ACTIONS
from pursuit.world.scene import WorldStep

log = logging.getLogger(__name__)
NO_OP = N_ACTIONS // 2  # index of the zero acceleration


@dataclass(frozen=True, kw_only=True)
class TrainConfig(Validated):
    """Length, checkpoints and logging of a training run."""

    iterations: int = param(400_000, low=0, doc="training iterations (paper: 400,000)")
    eval_every_it: int = param(80_000, low=1, doc="evaluation checkpoints at 0 and every n iterations (Fig. 6)")
    resume_every_it: int = param(2_000, low=1, doc="resume checkpoints (atomic) every n iterations")
    log_every_it: int = param(500, low=1, doc="metrics window, iterations")
    controller_start_it: int = param(3_000, low=0, doc="eye still and no RL before this: stage 2 pre-learns (TUNING §0.2)")
    threads: int = param(1, low=1, high=256, doc="torch CPU threads")
    divergence_limit: float = param(1e6, low=1.0, doc="stop when |TD error| or a feature exceeds this")

    def _check(self) -> None:
        from pursuit.config import ConfigError

        if self.resume_every_it % self.log_every_it:
            raise ConfigError(f"resume_every_it = {self.resume_every_it} must be a multiple of "
                              f"log_every_it = {self.log_every_it} (checkpoints fall on window boundaries)")


@dataclass(frozen=True, kw_only=True)
class LearnerConfig(Validated):
    """The learner: visual pathway, feature normalisation and controller."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    visual_norm: feat.NormConfig = field(default_factory=feat.NormConfig)
    proprio_norm: feat.NormConfig = field(default_factory=feat.NormConfig)
    controller: NacConfig = field(default_factory=NacConfig)


@dataclass
class LearnerState:
    """Everything the learner carries between iterations (checkpointed whole)."""

    encoder: EncoderState
    nac: NacState
    visual_norm: feat.NormState
    proprio_norm: feat.NormState
    features_prev: Tensor  # (B, 528) f(s) of the previous step
    psi_prev: Tensor  # (B, 2, n_params) ψ of the previous action
    has_prev: Tensor  # (B,) bool: the previous step chose an action the NAC may learn from
    policy_gen: torch.Generator


def init_learner(cfg: LearnerConfig, seed: int, n_trials: int = 1) -> LearnerState:
    """A fresh learner from the named streams ``encoder.init``, ``controller.init`` and ``policy.sample``."""
    encoder = init_encoder(cfg.encoder, torch_stream(seed, "encoder.init"), batch=n_trials)
    nac = init_nac(cfg.controller, n_trials, torch_stream(seed, "controller.init"))
    n_features = cfg.controller.actor.n_visual + cfg.controller.actor.n_proprio
    return LearnerState(
        encoder=encoder,
        nac=nac,
        visual_norm=feat.init_norm(cfg.controller.actor.n_visual),
        proprio_norm=feat.init_norm(cfg.controller.actor.n_proprio),
        features_prev=torch.zeros(n_trials, n_features),
        psi_prev=torch.zeros_like(nac.theta),
        has_prev=torch.zeros(n_trials, dtype=torch.bool),
        policy_gen=torch_stream(seed, "policy.sample"),
    )


@dataclass
class Decision:
    """One learner step's outputs."""

    actions: np.ndarray  # (B, 2) int action indices
    reward: Tensor  # (B,) r(t), Eq. 11
    probs: Tensor  # (B, 2, 11)
    td_error: Tensor  # (B,)
    phi_v: Tensor  # (B, 512) raw visual features
    diagnostics: dict[str, Tensor]


def observation_tensors(steps: list[WorldStep]) -> tuple[Tensor, Tensor, Tensor]:
    """Windows (B, 2, 55, 55), raw proprioception (B, 16) and reset flags (B,) from B world steps."""
    windows = torch.from_numpy(np.stack([np.stack([s.fine, s.coarse]) for s in steps]).astype(np.float32))
    proprio = torch.from_numpy(np.stack([s.proprio for s in steps]).astype(np.float32))
    return windows, proprio, torch.tensor([s.reset for s in steps])


def learner_step(
    cfg: LearnerConfig, st: LearnerState, windows: Tensor, proprio: Tensor, reset: Tensor,
    learn: bool = True, act: bool = True, greedy: bool = False, visual_off: bool = False,
) -> tuple[Decision, LearnerState]:
    """Perceive, learn from the previous action's reward, and choose the next action (B trials).

    Args:
        windows: (B, 2, 55, 55) fine and coarse foveae; proprio: (B, 16) raw readings; reset: (B,) bool.
        learn: update encoder statistics and the controller (False at test time: statistics frozen).
        act: choose actions with the policy (False: the eye is held still with the no-op action).
        greedy: most probable action instead of a sample.
        visual_off: replace the normalised φ_v by 0, its expected value ("proprioception only", ALGORITHMS §9.1).
    """
    encoder = reset_streams(st.encoder, reset) if bool(reset.any()) else st.encoder
    pcfg = cfg.proprio_norm if learn else replace(cfg.proprio_norm, learn=False)
    phi_p, u, proprio_norm = feat.proprio_features(pcfg, st.proprio_norm, proprio)
    enc, encoder = encode_step(cfg.encoder, encoder, windows, u)
    vcfg = cfg.visual_norm if learn else replace(cfg.visual_norm, learn=False)
    visual_norm = feat.update_norm(vcfg, st.visual_norm, enc.phi_v)
    phi_v = torch.zeros_like(enc.phi_v) if visual_off else feat.normalise(vcfg, visual_norm, enc.phi_v)
    features = torch.cat([phi_v, phi_p], dim=-1)
    nac, diag = st.nac, {"td_error": torch.zeros(len(reset))}
    allowed = st.has_prev & enc.valid
    if learn and bool(allowed.any()):
        nac, diag = nac_update(cfg.controller, nac, st.features_prev, st.psi_prev, enc.reward, features, allowed)
    fwd = actor_forward(cfg.controller.actor, nac.theta, phi_v, phi_p)
    if act:
        actions = sample_actions(fwd.probs, st.policy_gen, greedy=greedy)
        psi = log_prob_gradient(cfg.controller.actor, nac.theta, fwd, actions) if learn else st.psi_prev
    else:
        actions = torch.full(fwd.probs.shape[:2], NO_OP, dtype=torch.int64)
        psi = st.psi_prev
    new = LearnerState(encoder, nac, visual_norm, proprio_norm, features, psi,
                       torch.full_like(st.has_prev, act), st.policy_gen)
    decision = Decision(actions.numpy(), enc.reward, fwd.probs, diag["td_error"], enc.phi_v,
                        {**enc.diagnostics, **diag})
    return decision, new


def check_finite(cfg: TrainConfig, st: LearnerState, decision: Decision) -> str | None:
    """Name of the first quantity that is NaN/inf or beyond the divergence limit, else None."""
    checks = {
        "visual features phi_v": decision.phi_v,
        "reward": decision.reward,
        "TD error": decision.td_error,
        "actor weights": st.nac.theta,
        "critic weights": st.nac.critic,
    }
    for name, value in checks.items():
        if not bool(torch.isfinite(value).all()):
            return f"{name} became NaN or infinite"
        if float(value.abs().max()) > cfg.divergence_limit:
            return f"{name} diverged (|value| = {float(value.abs().max()):.3g} > {cfg.divergence_limit:g})"
    return None


def step_metrics(decision: Decision, steps: list[WorldStep], velocity_limit: float) -> dict[str, float]:
    """Per-iteration scalars (trial 0 of the batch) for the metrics window."""
    s = steps[0]
    err = s.target_velocity_deg - s.eye_velocity_deg
    probs = decision.probs[0]
    row = {
        "reward": float(decision.reward[0]),
        "slip_sq": float(err @ err) / 2,
        "at_velocity_limit": float(np.any(np.abs(s.eye_velocity_deg) >= velocity_limit - 1e-6)),
        "entropy_pan": float(entropy(probs)[0]),
        "entropy_tilt": float(entropy(probs)[1]),
        "pmax": float(probs.max(-1).values.mean()),
        "p_no_op": float(probs[:, NO_OP].mean()),
        "action_pan": float(decision.actions[0, 0]),
        "action_tilt": float(decision.actions[0, 1]),
        "td_error_sq": float(decision.td_error[0] ** 2),
        "target_speed_sq": float(s.target_velocity_deg @ s.target_velocity_deg) / 2,
    }
    for k, v in decision.diagnostics.items():
        if k != "td_error" and v.numel() > 0:
            row[k] = float(v.float().mean())
    return row


def window_row(means: dict[str, float], iteration: int, session_type: int, seconds: float) -> dict[str, float]:
    """One metrics row: window means plus derived RMSEs."""
    row = {"iteration": iteration, "session_type": session_type, "it_per_s": seconds, **means}
    if "slip_sq" in means:
        row["rmse"] = math.sqrt(means.pop("slip_sq"))
        row.pop("slip_sq", None)
    if "target_speed_sq" in means:
        row["rmse_still_eye"] = math.sqrt(means.pop("target_speed_sq"))
        row.pop("target_speed_sq", None)
    return row


def window_diagnostics(cfg: LearnerConfig, st: LearnerState) -> tuple[dict[str, float], LearnerState]:
    """Slow stage-2 health numbers, once per metrics window (TUNING §6 item 6): mean pairwise subspace overlap
    and live nodes (won at least once in the window) per scale; the live-node counters restart."""
    if st.encoder.stage2 is None:
        return {}, st
    rep = encoder_report(cfg.encoder, st.encoder)
    row = {}
    for i, scale in enumerate(("fine", "coarse")):
        row[f"s2_overlap_{scale}"] = float(rep["s2_overlap"][i])
        row[f"s2_live_{scale}"] = float(rep["s2_live"][i])
    _, stage2 = s2.reset_window(st.encoder.stage2)
    return row, replace(st, encoder=replace(st.encoder, stage2=stage2))
