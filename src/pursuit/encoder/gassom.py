"""GASSOM: generative adaptive subspace self-organizing map (encoder layer; used by stage 1 and stage 2).

Chandrapala & Shi (2015), as used by Wijesinghe, Triesch & Shi (2018) Eqs. 2, 4 (projections) and 5 (squared
lengths). docs/model.md §3 is the specification; docs/tuning.md §9.4 adds the per-node step. One GASSOM per scale s;
all S scales are held together in one state and processed in one batched call. Every (env b, scale s, patch p)
is its own HMM chain ("stream"); streams of the same scale share the bases and the transition matrix.

Shapes: B envs, S scales, P patches (streams per env and scale), D input dim, N nodes on a
sqrt(N) x sqrt(N) lattice, K subspace dim (2). Everything is float32 torch; nothing loops over nodes or streams.

Typical use (one iteration)::

    cfg = GassomConfig(n_nodes=256, dim=100)
    st = init_state(cfg, n_scales=2, gen=torch_stream(seed, "encoder.init"), device="cpu")
    x = normalise(x_raw)                        # (B,S,P,D) zero-mean, unit-norm rows (the model assumes |x| = 1)
    proj = project(st, x)                       # (B,S,P,N,K)   Eq. 2: p = B^T x
    q = energy(proj)                            # (B,S,P,N)     squared projection lengths
    post = filter(cfg, st, q, belief)           # (B,S,P,N)     one forward (filtering) step; belief None = reset
    st = update(cfg, st, x, proj, post, prev_belief=belief)   # new state; inputs are never mutated
    belief = post

Config fields pick the variants: ``step_rule`` ("patch_sum": Σ over samples, the GASSOM code and the stage-1 fast
rule with lr/8; "patch_mean": Σ/(B·P), the first stage-2 rule (docs/model.md §3.12); "per_node": Σ/max(1, Σ_k h_ki) with
unit-length coefficients, docs/tuning.md §9.4 (2)), ``winner`` ("hard": h = G[c]; "soft": h = γ̂ G), ``prior`` ("learned":
online EM of docs/model.md §3.6; "fixed": the Gaussian-plus-uniform matrix of §3.6; "uniform": no temporal prior at all).
The caller owns the beliefs (filter states) and resets them (pass ``None``) when the image stream breaks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from pursuit.config import ConfigError, Validated, param
from pursuit.encoder.geometry import lattice_dist2, lattice_distance_table, orthonormalise, weighted_outer_sum
from pursuit.encoder.reductions import argmax_last, pair_sum

_EPS = 1e-8
_LOG_TINY = -60.0  # log of the smallest neighbourhood weight kept (see neighbourhood)


@dataclass(frozen=True, kw_only=True)
class GassomConfig(Validated):
    """Hyper-parameters of one GASSOM (shared by all scales). Defaults: the stage-1 fast online rule
    (docs/tuning.md §2, §10.1: one frame of P streams per update, lr 0.08/8 on the patch sum, τ 5k, fixed A)."""

    n_nodes: int = param(256, low=1, doc="N, nodes on a square sqrt(N) x sqrt(N) lattice")
    dim: int = param(100, low=2, doc="D, input dimension (100 stage 1, 1024 stage 2)")
    k: int = param(2, low=1, high=8, doc="K, subspace dimension per node")
    sigma_n: float = param(0.2, low=1e-3, high=10.0, doc="σ_N, noise SD off the subspace (emission)")
    sigma_w: float = param(2.0, low=1e-3, high=100.0, doc="σ_W, coefficient SD inside the subspace (emission)")
    lr0: float = param(0.01, low=0.0, high=10.0, doc="λ_A, initial learning-rate amplitude (docs/model.md §3.5)")
    lr_min: float = param(1.25e-5, low=0.0, high=10.0, doc="λ_C, learning-rate floor")
    lr_tau: float = param(5000.0, low=1.0, doc="T_λ, learning-rate decay constant (updates)")
    sigma_h0: float = param(2.0, low=0.0, high=100.0, doc="σ_A, initial neighbourhood SD (lattice units)")
    sigma_h_min: float = param(0.5, low=1e-3, high=100.0, doc="σ_C, neighbourhood SD floor")
    sigma_h_tau: float = param(5000.0, low=1.0, doc="T_σ, neighbourhood decay constant (updates)")
    step_rule: Literal["patch_sum", "patch_mean", "per_node"] = param("patch_sum", doc="how sample corrections pool")
    winner: Literal["hard", "soft"] = param("hard", doc="hard: h = G[argmax γ̂] (eq. 2.33); soft: h = γ̂ G (2.34)")
    prior: Literal["learned", "fixed", "uniform"] = param("fixed", doc="transition prior used by the filter")
    trans_lr: float = param(1e-3, low=0.0, high=1.0, doc="λ_tp, online-EM rate of the transition stats (docs/model.md §3.6)")
    trans_sigma: float = param(1.25, low=1e-3, high=100.0, doc="σ_Tr of the fixed transition matrix (docs/model.md §3.6)")
    trans_rho: float = param(0.4, low=0.0, high=1.0, doc="ρ, uniform mixing of the fixed transition matrix")
    trans_init_noise: float = param(5e-4, low=0.0, high=1.0, doc="U(±a)/N noise of the learned A's init (NECO)")

    def _check(self) -> None:
        side = math.isqrt(self.n_nodes)
        if side * side != self.n_nodes:
            raise ConfigError(f"n_nodes = {self.n_nodes} must be a perfect square (lattice side sqrt(N))")
        if self.k >= self.dim:
            raise ConfigError(f"k = {self.k} must be smaller than dim = {self.dim}")


@dataclass
class GassomState:
    """Everything a GASSOM learns (checkpointed whole; see :func:`state_dict`).

    Attributes:
        bases: (S,N,D,K) float32, orthonormal columns per node (B_{s,n} of Eq. 2). Stored as the transposed
            view of a contiguous (S,N,K,D) tensor so that every basis vector is contiguous and the GEMMs need
            no copies; any layout is accepted as input (only speed differs).
        trans: (S,N,N) float32, the row-stochastic transition matrix A; row i = previous node, column j = next node
            (kept as A, not log A: each step uses A, and a log here and an exp there cost 0.3 ms per step).
        trans_stats: (S,N,N) float32, online-EM sufficient statistics (joint two-slice mass; docs/model.md §3.6).
        step: (S,) int64, updates applied per scale (drives the schedules of docs/model.md §3.5). Per scale because the S
            axis may also hold independent trials (:func:`pursuit.encoder.pathway.stack_trials`), which may skip
            different steps.
    """

    bases: Tensor
    trans: Tensor
    trans_stats: Tensor
    step: Tensor

    @property
    def n_scales(self) -> int:
        return int(self.bases.shape[0])


def fixed_transition(cfg: GassomConfig, device: str | torch.device = "cpu") -> Tensor:
    """Fixed transition matrix A (N,N) of docs/model.md §3.6 [NECO 2.11]: ρ/N + (1−ρ)·row-normalised Gaussian.

    Each row is normalised by its own sum (the MATLAB ``genTransProbG.m`` divides by the middle row's sum)."""
    g = torch.exp(-lattice_dist2(cfg.n_nodes, device) / (2.0 * cfg.trans_sigma**2))
    g = g / g.sum(-1, keepdim=True)
    return cfg.trans_rho / cfg.n_nodes + (1.0 - cfg.trans_rho) * g


def normalise(x: Tensor, eps: float = _EPS) -> Tensor:
    """Zero-mean, unit-norm along the last axis (docs/model.md §2); a blank input stays ≈ 0. (...,D) -> (...,D)."""
    x = x - x.mean(-1, keepdim=True)
    return x / x.norm(dim=-1, keepdim=True).clamp_min(eps)


def init_state(
    cfg: GassomConfig, n_scales: int, gen: torch.Generator, device: str | torch.device = "cpu"
) -> GassomState:
    """Random orthonormal bases (N(0,1) columns then Gram–Schmidt, docs/model.md §3.8) and the transition prior of ``cfg``.

    Args:
        cfg: the GASSOM config.
        n_scales: S, independent GASSOMs held together.
        gen: torch generator on ``device`` (e.g. ``rng.torch_stream(seed, "encoder.init")``).
        device: where the state lives.
    """
    s, n, d, k = n_scales, cfg.n_nodes, cfg.dim, cfg.k
    bases = orthonormalise(torch.randn(s, n, k, d, generator=gen, device=device).transpose(-1, -2))
    if cfg.prior == "fixed":
        a = fixed_transition(cfg, device).expand(s, n, n).clone()
    elif cfg.prior == "learned":
        noise = (torch.rand(s, n, n, generator=gen, device=device) * 2 - 1) * cfg.trans_init_noise
        a = (1.0 / n + noise).clamp_min(_EPS)
        a = a / a.sum(-1, keepdim=True)
    else:
        a = torch.full((s, n, n), 1.0 / n, device=device)
    return GassomState(
        bases=bases, trans=a, trans_stats=a / n, step=torch.zeros(s, dtype=torch.int64, device=device)
    )


def _rows(bases: Tensor) -> Tensor:
    """(S,N,D,K) -> (S,N·K,D) basis vectors as rows; a free view for the storage layout of GassomState."""
    s, n, d, k = bases.shape
    return bases.transpose(-1, -2).reshape(s, n * k, d)


def project(state: GassomState, x: Tensor) -> Tensor:
    """Projections onto every node's subspace, Eq. 2: p_{s,n,i} = B_{s,n}ᵀ x_{s,i}.

    Args:
        state: GASSOM state with bases (S,N,D,K).
        x: (B,S,P,D) inputs (unit norm expected by the emission model).

    Returns:
        (B,S,P,N,K) coefficients.
    """
    b, s, p, d = x.shape
    _, n, _, k = state.bases.shape
    xs = x.transpose(0, 1).reshape(s, b * p, d)  # (S,BP,D)
    c = torch.bmm(xs, _rows(state.bases).transpose(1, 2))  # (S,BP,NK): one GEMM per scale
    return c.view(s, b, p, n, k).transpose(0, 1)


def energy(proj: Tensor) -> Tensor:
    """Squared projection lengths q = ‖p‖² (the complex-cell energy, Eq. 5's summand): (...,N,K) -> (...,N)."""
    if proj.shape[-1] == 2:  # same float32 result; a strided size-2 reduction is ~4x slower
        return pair_sum(proj.square())
    return proj.pow(2).sum(-1)


def beta(cfg: GassomConfig) -> float:
    """Effective inverse temperature of the emission, β = 1/(2σ_N²) − 1/(2σ_W²) (docs/model.md §3.2).

    log P(x|z_n) = β·q_n + const for every x (the ‖x‖² term is common to all nodes)."""
    return 0.5 / cfg.sigma_n**2 - 0.5 / cfg.sigma_w**2


class Prior(NamedTuple):
    """The HMM's prediction step of :func:`filter_with_prior`, kept for the transition update of the same step."""

    trans: Tensor  # (S,N,N) A, the state's
    predicted: Tensor  # (S,BP,N) γ̂(t−1)·A, clamped at 1e-30 (read-only: the filter's logits come from its log)


def _prior(cfg: GassomConfig, state: GassomState, belief: Tensor | None) -> Prior | None:
    """γ̂(t−1)·A per stream, or None when the prior is flat (reset or ``prior='uniform'``)."""
    if belief is None or cfg.prior == "uniform":
        return None
    b, s, p, n = belief.shape
    trans = state.trans
    g = belief.transpose(0, 1).reshape(s, b * p, n)
    return Prior(trans, torch.bmm(g, trans).clamp_min_(1e-30))  # (S,BP,N): prediction through Aᵀ


def filter(cfg: GassomConfig, state: GassomState, energy: Tensor, belief: Tensor | None) -> Tensor:  # noqa: A001
    """One HMM forward (filtering) step per stream, in the log domain [NECO 2.25–2.26; docs/model.md §3.3].

    γ̂_n(t) ∝ exp(β q_n(t)) · Σ_m γ̂_m(t−1) a_mn.

    Args:
        cfg: config (σ_N, σ_W and the prior mode).
        state: provides trans (S,N,N).
        energy: (B,S,P,N) squared projection lengths q.
        belief: (B,S,P,N) previous posteriors γ̂(t−1), or None at the start / after a reset (uniform π).

    Returns:
        (B,S,P,N) posteriors, rows summing to 1.
    """
    return filter_with_prior(cfg, state, energy, belief)[0]


def filter_with_prior(cfg: GassomConfig, state: GassomState, energy: Tensor,
                      belief: Tensor | None) -> tuple[Tensor, Prior | None]:
    """:func:`filter`, and its prediction step γ̂(t−1)·A, which :func:`update` takes as ``prior`` so that the
    transition update does not compute the same product again (docs/speed.md, "The non-GEMM work of a
    training iteration")."""
    logit = beta(cfg) * energy
    prior = _prior(cfg, state, belief)
    if prior is not None:
        b, s, p, n = belief.shape
        logit = logit.add_(prior.predicted.log().view(s, b, p, n).transpose(0, 1))  # logit is a fresh tensor
    return torch.softmax(logit, dim=-1), prior


def schedules(cfg: GassomConfig, step: Tensor) -> tuple[Tensor, Tensor]:
    """Learning rate λ(n) = λ_A e^{−n/T_λ} + λ_C and neighbourhood σ_h(n) = σ_A e^{−n/T_σ} + σ_C (docs/model.md §3.5).

    Tensor arithmetic (no host sync on a GPU). Returns two float32 tensors shaped like ``step`` ((S,) per scale)."""
    n = step.to(torch.float32)
    lr = cfg.lr0 * torch.exp(-n / cfg.lr_tau) + cfg.lr_min
    sig = cfg.sigma_h0 * torch.exp(-n / cfg.sigma_h_tau) + cfg.sigma_h_min
    return lr, sig


def neighbourhood(cfg: GassomConfig, posterior: Tensor, sigma_h: Tensor) -> Tensor:
    """Per-sample node weights h (B,S,P,N) from posteriors (B,S,P,N) and σ_h (S,): un-normalised lattice Gaussian,
    1 at the winner (GASSOM code convention, docs/model.md §3.4); hard: h = G[argmax γ̂] (eq. 2.33), soft: h = γ̂ G (eq. 2.34)."""
    _, idx, d2 = lattice_distance_table(cfg.n_nodes, str(posterior.device))  # one exp per distinct squared distance
    s = posterior.shape[1]
    arg = -d2 / (2.0 * sigma_h.reshape(-1, 1).expand(s, 1) ** 2)  # (S,L)
    # weights < e^-60 become 0 (~1e-18 ulp of a basis entry): float32 denormals (σ_h ≈ 0.3) slow every later pass
    table = torch.exp(arg.clamp_min(_LOG_TINY)).masked_fill_(arg < _LOG_TINY, 0.0)
    if cfg.winner == "soft":
        return posterior @ table[:, idx]  # G (S,N,N), symmetric
    win = argmax_last(posterior)  # (B,S,P)
    rows = idx.index_select(0, win.flatten()).view(*win.shape, -1)  # (B,S,P,N) indexes into each scale's table
    offset = torch.arange(s, device=rows.device).mul_(table.shape[1]).view(1, s, 1, 1)
    # G[c] row per sample: index_select on the flat table gives take's result in half its time (docs/speed.md)
    return table.view(-1).index_select(0, (rows + offset).view(-1)).view(rows.shape)


def _basis_step(cfg: GassomConfig, bases: Tensor, x: Tensor, proj: Tensor, h: Tensor, lr: Tensor,
                q: Tensor | None = None) -> Tensor:
    """B + λ·D before orthonormalisation, with the pooled correction [docs/model.md §3.4; NECO eq. 2.33]

        D_i = Σ_k W_ki (x_k p_kiᵀ − B_i p_ki p_kiᵀ),   W = h/‖p‖ (‖x‖ = 1),

    divided by the pooling of ``cfg.step_rule``. Computed on rows as λ·Σ W p xᵀ + (I − λM_i) B_iᵀ with
    M_i = Σ_k W_ki p_ki p_kiᵀ: one GEMM plus one batched K×K product; ``q`` = energy(proj) if the caller has it.
    Returns (S,N,D,K) (a view of rows)."""
    b, s, p, d = x.shape
    n, k = proj.shape[-2:]
    pc = proj.transpose(0, 1).reshape(s, b * p, n, k)  # (S,BP,N,K)
    hs = h.transpose(0, 1).reshape(s, b * p, n)
    if k != 2:
        norm = pc.norm(dim=-1)
    else:  # ‖p‖ from the energies: the caller's if given (the same values), else made here
        norm = energy(pc).sqrt_() if q is None else q.transpose(0, 1).reshape(s, b * p, n).sqrt()
    w = hs / (norm + _EPS)  # (S,BP,N)
    if cfg.step_rule == "patch_mean":
        w = w / (b * p)
    elif cfg.step_rule == "per_node":  # docs/tuning.md §9.4 (2): move each node towards the mean of its own samples
        w = w / hs.sum(1, keepdim=True).clamp_min(1.0)
    wc = (lr.reshape(-1, 1, 1) * w)[..., None] * pc  # (S,BP,N,K), λ (S,) folded in
    xs = x.transpose(0, 1).reshape(s, b * p, d)
    xp = torch.bmm(wc.reshape(s, b * p, n * k).transpose(1, 2), xs).view(s * n, k, d)  # λ Σ W p xᵀ
    m = weighted_outer_sum(wc, pc)  # λ M_i (S·N,K,K)
    eye = torch.eye(k, dtype=x.dtype, device=x.device)
    rows = bases.transpose(-1, -2).reshape(s * n, k, d)
    new_rows = xp.baddbmm_(eye - m, rows)  # (I − λM) Bᵀ + λ Σ W p xᵀ, in place (xp is ours): no 4 MB copy
    return new_rows.view(s, n, k, d).transpose(-1, -2)


def _transition_step(
    cfg: GassomConfig, state: GassomState, prev: Tensor, post: Tensor, prior: Prior | None = None
) -> tuple[Tensor, Tensor]:
    """Online EM of the transition matrix (docs/model.md §3.6):
    Ξ = A ⊙ (Γ̂(t−1)ᵀ (Γ̂(t) ⊘ Γ̂(t−1)A)) / K, then stats ← (1−λ_tp) stats + λ_tp Ξ and A = rownorm(stats + ε_a). ``post ⊘ prior`` equals E ⊘ c.

    ``prior``: the filter's γ̂(t−1)·A from ``prev`` and this state (:func:`filter_with_prior`), else computed here.

    Returns (trans, trans_stats), each (S,N,N)."""
    b, s, p, n = post.shape
    g0 = prev.transpose(0, 1).reshape(s, b * p, n)
    g1 = post.transpose(0, 1).reshape(s, b * p, n)
    prior = prior if prior is not None else _prior(cfg, state, prev)  # cfg.prior is "learned" here: never None
    a = prior.trans
    ratio = g1 / prior.predicted  # (S,BP,N), out of place: the prior may be the filter's
    xi = torch.bmm(g0.transpose(1, 2), ratio).mul_(a).div_(b * p)  # (S,N,N), sums to 1 per scale
    stats = xi.mul_(cfg.trans_lr).add_((1.0 - cfg.trans_lr) * state.trans_stats)
    a_new = stats + 1e-8 / n
    a_new = a_new.div_(a_new.sum(-1, keepdim=True))
    return a_new, stats


def update(cfg: GassomConfig, state: GassomState, x: Tensor, proj: Tensor, posterior: Tensor,
           prev_belief: Tensor | None = None, scale_mask: Tensor | None = None, prior: Prior | None = None,
           q: Tensor | None = None) -> GassomState:
    """One online learning step [NECO eq. 2.33 (hard) / 2.34 (soft), docs/model.md §3.4, §3.6, §3.9].

    B_i ← orth(B_i + λ(n)·D_i) with the winners of ``posterior`` and the lattice neighbourhood, then (prior
    'learned' and ``prev_belief`` given) the online-EM transition update; the step counter advances by one.

    Args:
        cfg: config.
        state: current state (not mutated).
        x: (B,S,P,D) unit-norm inputs that produced ``proj``.
        proj: (B,S,P,N,K) = project(state, x).
        posterior: (B,S,P,N) = filter(...) for this x.
        prev_belief: (B,S,P,N) the posteriors fed to ``filter`` (γ̂(t−1)); None after a reset, which skips the
            transition update ("do not update on the first step after a reset", docs/model.md §3.6).
        scale_mask: (S,) bool, the scales that learn; the others keep their state and step exactly (None = all).
            The update is computed for every scale and the others' results are dropped, so that a scale's
            result never depends on the other scales (trials held along S,
            :func:`pursuit.encoder.pathway.stack_trials`).
        prior: the prediction step that ``filter_with_prior`` made from ``prev_belief`` and this state (None:
            the transition update computes it).
        q: (B,S,P,N) energy(proj), when the caller has it (saves computing it again; None: computed).

    Returns:
        A new GassomState.
    """
    lr, sigma_h = schedules(cfg, state.step)
    h = neighbourhood(cfg, posterior, sigma_h)
    bases = orthonormalise(_basis_step(cfg, state.bases, x, proj, h, lr, q))
    trans, stats = state.trans, state.trans_stats
    if cfg.prior == "learned" and prev_belief is not None and cfg.trans_lr > 0:
        trans, stats = _transition_step(cfg, state, prev_belief, posterior, prior)
    if scale_mask is None:
        return replace(state, bases=bases, trans=trans, trans_stats=stats, step=state.step + 1)
    m = scale_mask.view(-1, 1, 1)
    rows = torch.where(m[..., None], bases.transpose(-1, -2), state.bases.transpose(-1, -2))  # keep the row layout
    return replace(
        state, bases=rows.transpose(-1, -2), trans=torch.where(m, trans, state.trans),
        trans_stats=torch.where(m, stats, state.trans_stats), step=state.step + scale_mask.to(state.step.dtype))


def transition(state: GassomState) -> Tensor:
    """Row-stochastic transition matrices A (S,N,N)."""
    return state.trans


def state_dict(state: GassomState) -> dict[str, Tensor]:
    """Plain-tensor dict of the state, loadable with ``torch.load(weights_only=True)``."""
    return {
        "bases": state.bases,
        "trans": state.trans,
        "trans_stats": state.trans_stats,
        "step": state.step,
    }


def load_state(d: dict[str, Tensor], device: str | torch.device | None = None) -> GassomState:
    """Inverse of :func:`state_dict` (extra keys, e.g. metadata, are ignored); tensors move to ``device`` if given.

    ``trans`` may be absent: then A = exp(``log_trans``), the form of the files written before 2026-12-24 (the A their
    code used), else uniform 1/N (e.g. frozen stage-1 files that ship bases only); ``trans_stats`` too (then A/N)."""

    def mv(t: Tensor) -> Tensor:
        return t if device is None else t.to(device)

    bases = mv(d["bases"])
    s, n = bases.shape[:2]
    if "trans" in d:
        trans = mv(d["trans"]).to(torch.float32)
    elif "log_trans" in d:
        trans = mv(d["log_trans"]).to(torch.float32).exp()
    else:
        trans = torch.full((s, n, n), 1.0 / n, device=bases.device)
    stats = d.get("trans_stats")
    stats = trans / trans.shape[-1] if stats is None else mv(stats).to(torch.float32)
    return GassomState(
        bases=bases.to(torch.float32),
        trans=trans,
        trans_stats=stats,
        # files written before the trial axis hold one count for all scales
        step=mv(d["step"]).to(torch.int64).reshape(-1).expand(s).clone(),
    )


__all__ = [
    "GassomConfig", "GassomState", "Prior", "beta", "energy", "filter", "filter_with_prior", "fixed_transition",
    "init_state", "load_state", "neighbourhood", "normalise", "project", "schedules", "state_dict", "transition",
    "update",
]
