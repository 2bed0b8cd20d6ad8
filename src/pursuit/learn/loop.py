"""Learn layer, the learner's step: the robot perceives, the encoder and the controller co-adapt online, and it
chooses its next action.

One iteration (docs/model.md §0): observe (render + senses) -> normalise proprioception -> encode (stage 1,
reward, predictor, stage 2) -> normalise φ_v -> actor-critic update for the previous action -> choose the next eye
acceleration (:func:`learner_step`) -> the world moves. The loop around it is :mod:`pursuit.learn.train`.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from pursuit.config import ConfigError, Validated, param
from pursuit.control.blind import actor_learning
from pursuit.control.dark import distil_step, distillation_kl, teacher_and_dark_forward
from pursuit.control.nac import NacConfig, NacState, init_nac, nac_update
from pursuit.control.policy import N_AXES, actor_forward, entropy, sample_actions
from pursuit.encoder import features as feat
from pursuit.encoder import stage2 as s2
from pursuit.encoder.pathway import (
    N_SCALES,
    EncoderConfig,
    EncoderState,
    encode,
    encoder_report,
    init_encoder,
    reset_streams,
    select_trial,
    stack_trials,
)
from pursuit.rng import torch_stream
from pursuit.world.eye import ACTIONS_DEG, NO_OP
from pursuit.world.scene import ON_HAND_RADIUS_M, WorldStep

log = logging.getLogger(__name__)
ACCELERATIONS = np.asarray(ACTIONS_DEG)  # (11,) deg/sample² of each action index


@dataclass(frozen=True, kw_only=True)
class TrainConfig(Validated):
    """Length, checkpoints and logging of a training run."""

    iterations: int = param(400_000, low=0, doc="training iterations (paper: 400,000)")
    eval_every_it: int = param(80_000, low=1, doc="evaluation checkpoints at 0 and every n iterations (Fig. 6)")
    resume_every_it: int = param(2_000, low=1, doc="resume checkpoints (atomic) every n iterations")
    log_every_it: int = param(500, low=1, doc="metrics window, iterations")
    controller_start_it: int = param(3_000, low=0, doc="eye still and no RL before this: stage 2 pre-learns (docs/tuning.md §0 item 2)")
    threads: int = param(1, low=1, high=256, doc="torch CPU threads")
    device: Literal["cpu", "cuda", "auto"] = param(
        "cpu", doc="where the learner computes: cpu, cuda, or auto (cuda when torch sees a GPU); the world and the "
        "policy's random streams stay on the CPU, so a run starts from the same state on every device")
    divergence_limit: float = param(1e6, low=1.0, doc="stop when |TD error| or a feature exceeds this")
    arm_dropout: float = param(0.0, low=0.0, high=1.0, doc="probability per training step that the learner reads the "
                               "arm as parked, as in the vision-only test (docs/controller.md); 0 is the paper's")

    def _check(self) -> None:
        if self.resume_every_it % self.log_every_it:
            raise ConfigError(f"resume_every_it = {self.resume_every_it} must be a multiple of "
                              f"log_every_it = {self.log_every_it} (checkpoints fall on window boundaries)")


# φ_v is nearly degenerate after a z-score (one common mode holds half its variance): whiten it, and keep statistics
# that span both session types (memory 10k iterations) so they do not jump at a switch (docs/controller.md)
VISUAL_NORM = feat.NormConfig(whiten_every=500, rate_floor=1e-4)


@dataclass(frozen=True, kw_only=True)
class LearnerConfig(Validated):
    """The learner: visual pathway, feature normalisation and controller."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    visual_norm: feat.NormConfig = field(default_factory=lambda: VISUAL_NORM)
    proprio_norm: feat.NormConfig = field(default_factory=feat.NormConfig)
    controller: NacConfig = field(default_factory=NacConfig)

    def _check(self) -> None:
        enc = self.encoder  # φ_v: both scales' stage-2 nodes (Eq. 5-6), or both scales' sparse-coding atoms
        n_features = N_SCALES * (enc.sparse.n_atoms if enc.architecture == "sparse_coding" else enc.stage2.n_nodes)
        if self.controller.actor.n_visual != n_features:
            raise ConfigError(f"learner.controller.actor.n_visual = {self.controller.actor.n_visual}, but the encoder "
                              f"gives {n_features} visual features (2 scales x learner.encoder.stage2.n_nodes, "
                              "or x learner.encoder.sparse.n_atoms for sparse coding): set them to match")


@dataclass
class LearnerState:
    """Everything the learner of B independent trials carries between iterations (checkpointed whole).

    Each trial has its own parameters, statistics and policy stream; :func:`stack_learners` and
    :func:`select_learner` convert between B single-trial states and one state of B trials."""

    encoder: EncoderState
    nac: NacState
    visual_norm: feat.NormState  # per trial: mean (B, 512)
    proprio_norm: feat.NormState  # per trial: mean (B, 16)
    features_prev: Tensor  # (B, 528) f(s) of the previous step
    psi_prev: Tensor  # (B, 2, n_params) ψ of the previous action
    actions_prev: Tensor  # (B, 2) int64 the previous action (the expected rule's advantage model learns from it)
    has_prev: Tensor  # (B,) bool: the previous step chose an action the NAC may learn from
    policy_gens: tuple[torch.Generator, ...]  # one per trial

    @property
    def n_trials(self) -> int:
        return int(self.has_prev.shape[0])


def resolve_device(name: str) -> torch.device:
    """The torch device for ``train.device``: "auto" is CUDA when torch sees a GPU, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError("train.device = \"cuda\" but torch sees no CUDA device (torch.cuda.is_available() is False: "
                          "no GPU or driver, or a CPU build of torch); use \"cpu\" or \"auto\"")
    return torch.device(name)


def to_device(obj, device: torch.device | str):
    """A learner state (or any part of it) with every tensor on ``device``; layouts are kept and generators stay on
    the CPU (they only draw the actions)."""
    if isinstance(obj, Tensor):
        return obj.to(device)
    if is_dataclass(obj):
        return type(obj)(**{f.name: to_device(getattr(obj, f.name), device) for f in fields(obj)})
    return obj


def init_learner(cfg: LearnerConfig, seed: int | list[int]) -> LearnerState:
    """A fresh learner from the named streams ``encoder.init``, ``controller.init`` and ``policy.sample`` of
    ``seed``; a list of seeds gives one independent trial per seed, each equal to ``init_learner(cfg, seed)``."""
    if not isinstance(seed, int):
        return stack_learners([init_learner(cfg, s) for s in seed])
    encoder = init_encoder(cfg.encoder, torch_stream(seed, "encoder.init"))
    nac = init_nac(cfg.controller, 1, torch_stream(seed, "controller.init"))
    n_features = cfg.controller.actor.n_visual + cfg.controller.actor.n_proprio
    return LearnerState(
        encoder=encoder,
        nac=nac,
        visual_norm=feat.init_norm(cfg.controller.actor.n_visual, n_trials=1),
        proprio_norm=feat.init_norm(cfg.controller.actor.n_proprio, n_trials=1),
        features_prev=torch.zeros(1, n_features),
        psi_prev=torch.zeros_like(nac.theta),
        actions_prev=torch.full((1, N_AXES), NO_OP, dtype=torch.int64),
        has_prev=torch.zeros(1, dtype=torch.bool),
        policy_gens=(torch_stream(seed, "policy.sample"),),
    )


def _cat_rows(items: list) -> object:
    """Concatenate dataclasses of per-trial tensors (leading trial axis) field by field."""
    first = items[0]
    return type(first)(**{f: None if getattr(first, f) is None else torch.cat([getattr(it, f) for it in items])
                          for f in first.__dataclass_fields__})


def stack_learners(states: list[LearnerState]) -> LearnerState:
    """One learner state of B trials from B single- (or multi-) trial states, in order (same iteration)."""
    return LearnerState(
        encoder=stack_trials([st.encoder for st in states]),
        nac=_cat_rows([st.nac for st in states]),
        visual_norm=_cat_rows([st.visual_norm for st in states]),
        proprio_norm=_cat_rows([st.proprio_norm for st in states]),
        features_prev=torch.cat([st.features_prev for st in states]),
        psi_prev=torch.cat([st.psi_prev for st in states]),
        actions_prev=torch.cat([st.actions_prev for st in states]),
        has_prev=torch.cat([st.has_prev for st in states]),
        policy_gens=tuple(g for st in states for g in st.policy_gens),
    )


def select_learner(st: LearnerState, index: int) -> LearnerState:
    """Trial ``index`` of a learner of B trials, as a single-trial state (tensors copied, generator shared)."""
    def row(obj):
        return type(obj)(**{f: None if getattr(obj, f) is None else getattr(obj, f)[index:index + 1].clone()
                            for f in obj.__dataclass_fields__})

    return LearnerState(
        encoder=select_trial(st.encoder, index), nac=row(st.nac), visual_norm=row(st.visual_norm),
        proprio_norm=row(st.proprio_norm), features_prev=st.features_prev[index:index + 1].clone(),
        psi_prev=st.psi_prev[index:index + 1].clone(), actions_prev=st.actions_prev[index:index + 1].clone(),
        has_prev=st.has_prev[index:index + 1].clone(),
        policy_gens=(st.policy_gens[index],),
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

    @functools.cached_property
    def host_scalars(self) -> tuple[list, list[list[float]], list[tuple[str, int, int]]]:
        """For :func:`step_metrics`, from one host copy for all trials: probs as (B, 2, 11) nested lists; per trial the
        reward, the TD error and every diagnostic's entries as Python floats (each exactly as ``float()`` of it);
        and each diagnostic's name, first index and size in those lists. A torch operation and a host read per
        scalar cost more than the metrics' arithmetic (docs/speed.md, "Stop 42"). Computed at the first read and
        kept: read it once the decision is final (nothing writes into a decision's tensors after
        :func:`learner_decide`)."""
        n, layout, parts, start = len(self.reward), [], [self.reward[:, None], self.td_error[:, None]], 2
        for name, value in self.diagnostics.items():
            if name != "td_error" and value.numel() > 0:
                part = value.reshape(n, -1).to(self.reward.device)  # float32 stays float32; other types go to
                parts.append(part if part.dtype == torch.float32 else part.double())  # float64, which holds them
                layout.append((name, start, part.shape[1]))
                start += part.shape[1]
        return self.probs.tolist(), torch.cat(parts, dim=1).tolist(), layout


def observation_tensors(steps: list[WorldStep]) -> tuple[Tensor, Tensor, Tensor]:
    """Windows (B, 2, 55, 55), raw proprioception (B, 16) and reset flags (B,) from B world steps."""
    windows = np.empty((len(steps), 2, *steps[0].fine.shape), np.float32)  # filled in place: one copy per window
    proprio = np.empty((len(steps), len(steps[0].proprio)), np.float32)
    for i, s in enumerate(steps):
        windows[i, 0], windows[i, 1], proprio[i] = s.fine, s.coarse, s.proprio
    return torch.from_numpy(windows), torch.from_numpy(proprio), torch.tensor([s.reset for s in steps])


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
        visual_off: replace the normalised φ_v by 0, its expected value ("proprioception only", docs/model.md §9.1);
            with ``controller.dark_policy_step`` > 0 the policy for the dark acts instead of θ (control/dark.py).
    """
    decision, finish = learner_decide(cfg, st, windows, proprio, reset, learn, act, greedy, visual_off)
    return decision, finish()


def learner_decide(
    cfg: LearnerConfig, st: LearnerState, windows: Tensor, proprio: Tensor, reset: Tensor,
    learn: bool = True, act: bool = True, greedy: bool = False, visual_off: bool = False,
) -> tuple[Decision, Callable[[], LearnerState]]:
    """:func:`learner_step` in two parts: the decision now, and the learning that the action does not depend on
    (the predictor and stage-2 steps, ψ of the chosen action, the entropy step) as a call that returns the new
    state. The training loop sets the world moving between the two, so that it renders while the learner
    learns (docs/speed.md, "The render off the critical path"); ``finish()`` gives exactly the state that
    :func:`learner_step` returns. Arguments as :func:`learner_step`."""
    dev = st.has_prev.device
    windows, proprio, reset = windows.to(dev), proprio.to(dev), reset.to(dev)  # one copy per step on a GPU
    encoder = reset_streams(st.encoder, reset) if bool(reset.any()) else st.encoder
    pcfg = cfg.proprio_norm if learn else replace(cfg.proprio_norm, learn=False)
    phi_p, u, proprio_norm = feat.proprio_features(pcfg, st.proprio_norm, proprio)
    enc, learn_encoder = encode(cfg.encoder, encoder, windows, u)
    vcfg = cfg.visual_norm if learn else replace(cfg.visual_norm, learn=False)
    visual_norm = feat.update_norm(vcfg, st.visual_norm, enc.phi_v)
    phi_v = torch.zeros_like(enc.phi_v) if visual_off else feat.normalise(vcfg, visual_norm, enc.phi_v)
    features = torch.cat([phi_v, phi_p], dim=-1)
    nac, diag = st.nac, {"td_error": torch.zeros(len(reset), device=dev)}
    allowed = st.has_prev & enc.valid
    if learn and bool(allowed.any()):
        nac, diag = nac_update(cfg.controller, nac, st.features_prev, st.psi_prev, enc.reward, features, allowed,
                                st.actions_prev)
    actor_phi_v, blind = _actor_visual_input(cfg, st, phi_v, learn and act)
    dark = cfg.controller.dark_policy_step > 0  # a policy for the dark of its own (control/dark.py)
    dark_acts = (blind & cfg.controller.dark_policy_drives_blind) | visual_off if dark else torch.zeros_like(blind)
    acting = torch.where(dark_acts[:, None, None], nac.dark_theta, nac.theta) if dark_acts.any() else nac.theta
    fwd = actor_forward(cfg.controller.actor, acting, actor_phi_v, phi_p)  # θ_D sees φ̃_v = 0 where it acts
    # θ's own policy where θ_D acted: its entropy for the diagnostics, its ψ for ``blind_off_policy_clip``
    own_fwd = actor_forward(cfg.controller.actor, nac.theta, actor_phi_v, phi_p) if learn and act and dark_acts.any() else fwd
    if act:  # each trial draws from its own (CPU) stream, so a trial's actions do not depend on the others
        probs = fwd.probs.cpu()
        actions = torch.cat([sample_actions(probs[i:i + 1], gen, greedy=greedy) for i, gen in enumerate(st.policy_gens)])
    else:
        actions = torch.full(fwd.probs.shape[:2], NO_OP, dtype=torch.int64)
    controller_diag = {  # per trial (B,): how much each pathway moves the logits; how far φ_v sits from its mean
        "logit_sd_visual": fwd.logits_visual.std(-1).mean(-1),
        "logit_sd_proprio": fwd.logits_proprio.std(-1).mean(-1),
        "phi_v_z_rms": phi_v.square().mean(-1).sqrt(),
    }
    if dark and learn and act:  # the teacher is the tested actor on the real φ̃_v, also on the blind steps
        # the entropy of θ itself: the logged entropy_pan/tilt are the acting policy's, θ_D's where it drives
        controller_diag["theta_entropy"] = entropy(own_fwd.probs).mean(-1)
        teacher, dark_fwd = teacher_and_dark_forward(cfg.controller, nac, acting, fwd, phi_v, phi_p, blind)
        controller_diag["dark_kl"] = distillation_kl(teacher, dark_fwd.probs)
    decision = Decision(actions.numpy(), enc.reward, fwd.probs, diag["td_error"], enc.phi_v,
                        {**enc.diagnostics, **diag, **controller_diag})

    def finish() -> LearnerState:
        new_nac, psi = nac, st.psi_prev
        if act and learn:
            psi, new_nac = actor_learning(cfg.controller, nac, fwd, own_fwd, actions.to(dev), blind, dark_acts,
                                          enc.valid, features)
            if dark:
                new_nac = distil_step(cfg.controller, new_nac, dark_fwd, teacher, enc.valid)
        return LearnerState(learn_encoder(), new_nac, visual_norm, proprio_norm, features, psi, actions.to(dev),
                            torch.full_like(st.has_prev, act), st.policy_gens)

    return decision, finish


def _actor_visual_input(cfg: LearnerConfig, st: LearnerState, phi_v: Tensor, training: bool) -> tuple[Tensor, Tensor]:
    """φ̃_v as the actor sees it (B, n_visual) and which trials are blind this step (B,) bool: while training, each
    trial's φ_v is replaced by 0 with probability ``controller.visual_dropout`` (its expected value, as in the
    proprioception-only test), drawn from the trial's policy stream so that a run stays reproducible and its
    default (0) draws nothing."""
    rate = cfg.controller.visual_dropout
    if not training or rate == 0:
        return phi_v, torch.zeros(len(phi_v), dtype=torch.bool, device=phi_v.device)
    blind = torch.cat([torch.rand(1, generator=gen) < rate for gen in st.policy_gens]).to(phi_v.device)
    return torch.where(blind[:, None], torch.zeros_like(phi_v), phi_v), blind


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
        # max |x|: NaN if any entry is NaN; abs then amax, 10x faster than vector_norm(inf) on the actor's weights
        largest = float(value.abs().amax()) if value.numel() else 0.0
        if not math.isfinite(largest):
            return f"{name} became NaN or infinite"
        if largest > cfg.divergence_limit:
            return f"{name} diverged (|value| = {largest:.3g} > {cfg.divergence_limit:g})"
    return None


def step_metrics(decision: Decision, steps: list[WorldStep], velocity_limit: float,
                 trial: int = 0) -> dict[str, float]:
    """Per-iteration scalars of one trial of the batch for the metrics window (``steps``: one per trial).

    The tensors come to the host once per decision (:attr:`Decision.host_scalars`) and the scalars are taken in
    Python: a torch or NumPy call per scalar costs more than the arithmetic, the more so in the loop, where the
    learner's large products have just emptied the caches (docs/speed.md, "Stop 42")."""
    s = steps[trial]
    all_probs, scalars, layout = decision.host_scalars
    probs, values = all_probs[trial], scalars[trial]  # [pan, tilt] x 11; [reward, TD error, diagnostics...]
    (target_pan, target_tilt), (eye_pan, eye_tilt) = s.target_velocity_deg.tolist(), s.eye_velocity_deg.tolist()
    slip_pan, slip_tilt = target_pan - eye_pan, target_tilt - eye_tilt
    # as control.policy.entropy, in float64
    ent = [-sum(p * math.log(max(p, 1e-12)) for p in axis) for axis in probs]
    td = values[1]
    row = {
        "reward": values[0],
        "slip_sq": (slip_pan * slip_pan + slip_tilt * slip_tilt) / 2,
        "at_velocity_limit": float(max(abs(eye_pan), abs(eye_tilt)) >= velocity_limit - 1e-6),
        "entropy_pan": ent[0],
        "entropy_tilt": ent[1],
        "pmax": (max(probs[0]) + max(probs[1])) / 2,
        "p_no_op": (probs[0][NO_OP] + probs[1][NO_OP]) / 2,
        "action_pan": float(decision.actions[trial, 0]),
        "action_tilt": float(decision.actions[trial, 1]),
        "td_error_sq": td * td,
        "target_speed_sq": (target_pan * target_pan + target_tilt * target_tilt) / 2,
    }
    # closed-loop gain: the expected acceleration against the ideal one (the slip of what the gaze falls on, just
    # seen), as window moments
    seen = s.foveated_slip_deg().tolist()
    row["gaze_on_hand"] = float(s.gaze_to_palm_m() <= ON_HAND_RADIUS_M)
    for axis, name in enumerate(("pan", "tilt")):
        ideal, exp_a = seen[axis], sum(p * a for p, a in zip(probs[axis], ACTIONS_DEG, strict=True))
        row.update({f"_m_ideal_{name}": ideal, f"_m_expected_{name}": exp_a, f"_m_ideal_sq_{name}": ideal * ideal,
                    f"_m_expected_sq_{name}": exp_a * exp_a, f"_m_cross_{name}": ideal * exp_a})
    for name, start, size in layout:  # a few numbers each: a Python mean is faster than any array's
        row[name] = float(sum(values[start:start + size])) / size
    return row


def window_diagnostics(cfg: LearnerConfig, st: LearnerState) -> tuple[list[dict[str, float]], LearnerState]:
    """Slow stage-2 health numbers, once per metrics window (docs/tuning.md §6 item 6): mean pairwise subspace overlap
    and live nodes (won at least once in the window) per scale, one row per trial; the live-node counters
    restart."""
    if st.encoder.stage2 is None:
        return [{} for _ in range(st.n_trials)], st
    rep = encoder_report(cfg.encoder, st.encoder)
    rows = []
    for t in range(st.n_trials):
        row = {}
        for i, scale in enumerate(("fine", "coarse")):
            row[f"s2_overlap_{scale}"] = float(rep["s2_overlap"][t * N_SCALES + i])
            row[f"s2_live_{scale}"] = float(rep["s2_live"][t * N_SCALES + i])
        rows.append(row)
    _, stage2 = s2.reset_window(st.encoder.stage2)
    return rows, replace(st, encoder=replace(st.encoder, stage2=stage2))
