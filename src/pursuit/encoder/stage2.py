"""Stage 2 of the visual pathway (paper Eq. 4-5, docs/model.md §3.12, docs/tuning.md §9.4): an online GASSOM per scale.

Input per patch: the normalised concatenation over the 256 stage-1 nodes of the actual and predicted projections,
x2 = normalise([p_1..p_256, p_hat_1..p_hat_256]) in R^1024 (predictive pathway), or of [p(t); p(t-1)] without
prediction (docs/model.md §7.1). Learning follows the docs/tuning.md §9.4 recipe, which replaced the first,
collapsing settings (docs/model.md §3.12):
(1) whiten x2 with statistics of a frozen burn-in, (2) per-node normalised step, (3) hard winners with a
fast-shrinking neighbourhood, (4) σ_N = 0.1. Phases, counted in stage-2 iterations: warm-up (nothing learns,
e.g. while the predictor settles) -> burn-in (second moments accumulate, no basis change) -> learning.

Stage 2 may receive a raw input r (B,S,P,R) with a fixed linear map x2 = r·A, A = ``in_map`` (S,R,D). Because the
whitened input W·x2/|W·x2| is scale-free, the centring, the normalisation and W fold into one fixed (R x D) matrix
A·C·W after the burn-in. With r = [x(t); x(t-1)] (R = 200, no prediction) or [x(t); p_hat(t)] (R = 612), where x
are the 100-d patches and A holds the fixed stage-1 bases, this removes 40-80% of the whitening arithmetic exactly.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from pursuit.config import ConfigError, Validated, param
from pursuit.encoder import gassom
from pursuit.encoder import whitening as wh
from pursuit.encoder.diagnostics import mean_overlap
from pursuit.encoder.geometry import orthonormalise
from pursuit.encoder.reductions import argmax_last


@dataclass(frozen=True, kw_only=True)
class Stage2Config(Validated):
    """Stage-2 GASSOM and its input whitening (docs/tuning.md §9.4 recipe; §10.2 for the 1024-d form)."""

    n_nodes: int = param(256, low=1, doc="M, stage-2 nodes per scale (16x16 lattice)")
    sigma_n: float = param(0.1, low=1e-3, doc="σ_N (β = 50); 0.2 gave near-flat posteriors (docs/tuning.md §4)")
    sigma_w: float = param(2.0, low=1e-3, doc="σ_W")
    lr0: float = param(0.04, low=0.0, doc="λ_A: λ starts at λ_A + λ_C = 0.05 (docs/tuning.md §9.4 (2))")
    lr_min: float = param(0.01, low=0.0, doc="λ_C: the 0.01 kept during RL (docs/tuning.md §9.4 'RL check')")
    lr_tau: float = param(2000.0, low=1.0, doc="T_λ in learning steps")
    sigma_h0: float = param(2.0, low=0.0, doc="σ_A of σ_h = 2 e^{-n/1000} + 0.3 (docs/tuning.md §9.4 (3))")
    sigma_h_min: float = param(0.3, low=1e-3, doc="σ_C")
    sigma_h_tau: float = param(1000.0, low=1.0, doc="T_σ in learning steps")
    prior: Literal["learned", "fixed", "uniform"] = param("learned", doc="HMM prior; uniform gave the same result")
    trans_lr: float = param(1e-3, low=0.0, high=1.0, doc="online-EM rate of the transition matrix (docs/model.md §3.6)")
    whiten: bool = param(True, doc="whiten the input from the burn-in statistics (without it stage 2 collapsed)")
    whiten_eps: float = param(1e-3, low=0.0, doc="eigenvalue floor, relative to the largest (1e-3 in 1024-d)")
    pca_dim: int = param(0, low=0, doc="k > 0: after the burn-in stage 2 runs on the top-k principal directions of its "
                         "input, whitened (docs/model.md §3.12, 'The PCA-reduced input'); 0: every direction")
    warmup_it: int = param(1000, low=0, doc="iterations before the burn-in (predictive pathway only, docs/tuning.md §10.2)")
    burnin_it: int = param(300, low=0, doc="iterations of whitening statistics (3e4 samples at P = 100)")
    belief_reset_it: int = param(500, low=0, doc="reset all HMM beliefs every n iterations (0: only on request)")
    learn: bool = param(True, doc="learn bases/transitions after the burn-in")
    center: bool = param(True, doc="zero-mean x2 before normalising (False: the input map already centres)")

    def _check(self) -> None:
        if self.whiten and self.burnin_it < 1:
            raise ConfigError("stage2.burnin_it must be >= 1 when stage2.whiten is true (the whitener needs data)")
        if self.pca_dim and not self.whiten:
            raise ConfigError("stage2.pca_dim > 0 needs stage2.whiten = true (the principal directions come from the "
                              "burn-in's statistics)")
        if self.pca_dim == 1:
            raise ConfigError("stage2.pca_dim must be 0 (off) or >= 2: a node's subspace is 2-d")


@functools.lru_cache(maxsize=16)  # once per step in training: a validated config costs more than reusing it
def gassom_config(cfg: Stage2Config, dim: int) -> gassom.GassomConfig:
    """The GASSOM settings of stage 2 for inputs of dimension ``dim`` (1024, or 198 in the exact no-prediction form)."""
    return gassom.GassomConfig(
        n_nodes=cfg.n_nodes, dim=dim, k=2, sigma_n=cfg.sigma_n, sigma_w=cfg.sigma_w, lr0=cfg.lr0,
        lr_min=cfg.lr_min, lr_tau=cfg.lr_tau, sigma_h0=cfg.sigma_h0, sigma_h_min=cfg.sigma_h_min,
        sigma_h_tau=cfg.sigma_h_tau, step_rule="per_node", winner="hard", prior=cfg.prior, trans_lr=cfg.trans_lr,
    )


@dataclass
class Stage2State:
    """Everything stage 2 learns or carries between iterations (plain tensors; checkpointable).

    Attributes:
        gassom: bases (S,M,D,2), transitions (S,M,M), learning-step counter.
        belief: (B,S,P,M) HMM filtering posteriors per patch stream.
        fresh: (B,S) bool, streams just reset: the next step uses the flat prior and skips learning.
        cov: (S,D,D) float64 sum of y yᵀ over the burn-in samples, or with an input map of R < D rows the same
            moments in its coordinates, Σ u uᵀ (S,R,R) with y = u·A·C (:mod:`pursuit.encoder.whitening`); an empty
            tensor once the whitener is made from it (the sums are spent then, and at D = 1024 they were 17 MB of
            every later checkpoint's 38). A checkpoint with D-coordinate sums beside an input map (written before
            the R-coordinate sums) goes on in D coordinates.
        cov_count: (S,) int64 number of burn-in samples summed per scale.
        in_map: (S,R,D) fixed input map A with x2 = r·A, or an empty tensor for x2 = r (R = D).
        whitener: (S,R,D) float32 A·C·W, with C the centring and W the symmetric whitening matrix, applied as
            y_w = r·whitener / |r·whitener|; an empty tensor until the burn-in ends. With ``pca_dim`` = k it is
            (S,R,k) and the bases (S,M,k,2) from then on.
        it: () int64 stage-2 iterations seen (drives the warm-up / burn-in phases and the belief resets).
        win_counts: (S,M) int64 wins per node since the last :func:`reset_window` ("live" nodes).
        lift: (S,D,k) float32 orthonormal top-k principal directions V_k with ``pca_dim`` = k after the burn-in
            (bases in the whitened D coordinates: V_k·B_k), else empty.
    """

    gassom: gassom.GassomState
    belief: Tensor
    fresh: Tensor
    cov: Tensor
    cov_count: Tensor
    in_map: Tensor
    whitener: Tensor
    it: Tensor
    win_counts: Tensor
    lift: Tensor


class Stage2Output(NamedTuple):
    """One step's results."""

    energy: Tensor  # (B,S,P,M) squared projection lengths |p_2|^2 (the summands of Eq. 5)
    posterior: Tensor  # (B,S,P,M)
    entropy: Tensor  # (S,) mean posterior entropy (nats; ln M = flat)
    switch_rate: Tensor  # (S,) fraction of non-fresh streams whose winner changed since t-1


def init_stage2(
    cfg: Stage2Config, n_scales: int, dim: int, batch: int, gen: torch.Generator, device: str | torch.device = "cpu",
    n_patches: int = 100, in_map: Tensor | None = None,
) -> Stage2State:
    """Random orthonormal bases, flat beliefs, empty burn-in statistics.

    Args:
        cfg: stage-2 settings.
        n_scales, dim, batch, n_patches: S, D (1024), B (envs), P (100 patch streams per env and scale).
        gen: torch generator on ``device``.
        in_map: (S,R,D) fixed map from the raw input r to x2 = r·A; None: r is x2.
    """
    if cfg.pca_dim > dim:
        raise ConfigError(f"stage2.pca_dim = {cfg.pca_dim} exceeds stage 2's input dimension {dim}")
    g = gassom.init_state(gassom_config(cfg, dim), n_scales, gen, device)
    m = cfg.n_nodes
    in_map = torch.zeros(0, device=device) if in_map is None else in_map.to(device=device, dtype=torch.float32)
    n_sum = in_map.shape[1] if wh.sums_in_input(in_map, dim, cfg.pca_dim) else dim  # the burn-in's coordinates
    return Stage2State(
        gassom=g, belief=torch.full((batch, n_scales, n_patches, m), 1.0 / m, device=device),
        fresh=torch.ones(batch, n_scales, dtype=torch.bool, device=device),
        cov=torch.zeros(n_scales, n_sum, n_sum, dtype=torch.float64, device=device),
        cov_count=torch.zeros(n_scales, dtype=torch.int64, device=device),
        in_map=in_map, whitener=torch.zeros(0, device=device),
        it=torch.zeros((), dtype=torch.int64, device=device),
        win_counts=torch.zeros(n_scales, m, dtype=torch.int64, device=device), lift=torch.zeros(0, device=device),
    )


def phase(cfg: Stage2Config, st: Stage2State) -> Literal["warmup", "burnin", "learn"]:
    """Phase at the current iteration (one host read of the counter)."""
    it = int(st.it)
    if it < cfg.warmup_it:
        return "warmup"
    return "burnin" if (cfg.whiten and it < cfg.warmup_it + cfg.burnin_it) else "learn"


def _apply(r: Tensor, mat: Tensor) -> Tensor:
    """r (B,S,P,R) times a per-scale matrix (S,R,D) -> (B,S,P,D), one GEMM per scale."""
    b, s, p, d_in = r.shape
    out = torch.bmm(r.transpose(0, 1).reshape(s, b * p, d_in), mat)
    return out.view(s, b, p, -1).transpose(0, 1)


def stage2_input(st: Stage2State, r: Tensor) -> Tensor:
    """Un-whitened stage-2 input x2 = r·A (B,S,P,D) (or r itself without an input map)."""
    return r if st.in_map.numel() == 0 else _apply(r, st.in_map)


def prepare_input(st: Stage2State, r: Tensor, whitened: bool, center: bool = True) -> Tensor:
    """Unit-norm stage-2 input y (B,S,P,D) from the raw input r (B,S,P,R) (docs/tuning.md §9.4 (1)).

    Un-whitened: y = normalise(x2) (zero-mean if ``center``, unit-norm). Whitened: y_w = W·y/|W·y| =
    r·(A·C·W)/|r·(A·C·W)|.
    """
    if not whitened:
        return _unwhitened(st, r, center)[0]
    yw = _apply(r, st.whitener)  # a fresh tensor: normalise it in place (saves a (B,S,P,D) allocation and pass)
    return yw.div_(yw.norm(dim=-1, keepdim=True).clamp_min(1e-8))


def _unwhitened(st: Stage2State, r: Tensor, center: bool) -> tuple[Tensor, Tensor]:
    """y = normalise(x2) (B,S,P,D) (zero-mean first if ``center``) and the norm (B,S,P,1) it was divided by."""
    x2 = stage2_input(st, r)
    if center:
        x2 = x2 - x2.mean(-1, keepdim=True)
    norm = x2.norm(dim=-1, keepdim=True).clamp_min(1e-8)  # gassom.normalise's floor
    return x2 / norm, norm


def _filter(gcfg: gassom.GassomConfig, st: Stage2State, q: Tensor) -> tuple[Tensor, gassom.Prior | None]:
    """Posteriors (B,S,P,M), and the prediction step from ``st.belief`` for the transition update; streams marked
    fresh use the flat initial distribution (docs/model.md §3.3 reset)."""
    post, prior = gassom.filter_with_prior(gcfg, st.gassom, q, st.belief)
    if bool(st.fresh.any()):
        flat = gassom.filter(gcfg, st.gassom, q, None)
        post = torch.where(st.fresh[:, :, None, None], flat, post)
    return post, prior


def _diagnostics(st: Stage2State, post: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Posterior entropy (S,), winner-switch rate (S,) and wins per node (S,M) of one step."""
    entropy = -(post * post.clamp_min(1e-30).log()).sum(-1).mean(dim=(0, 2))
    win = argmax_last(post)  # (B,S,P)
    keep = (~st.fresh).to(post.dtype)[:, :, None]  # (B,S,1)
    switched = (win != argmax_last(st.belief)).to(post.dtype) * keep
    switch = switched.sum(dim=(0, 2)) / (keep.sum(dim=(0, 2)) * post.shape[2]).clamp_min(1.0)
    s, m = post.shape[1], post.shape[-1]
    idx = win.transpose(0, 1).reshape(s, -1)  # (S,BP) winners; counted without a (B,S,P,M) one-hot
    wins = torch.zeros(s, m, dtype=torch.int64, device=post.device).scatter_add_(1, idx, torch.ones_like(idx))
    return entropy, switch, wins


def _burnin(cfg: Stage2Config, st: Stage2State, y: Tensor, r: Tensor, norm: Tensor, keep: Tensor) -> Stage2State:
    """Accumulate the second moments of the samples in the burn-in's coordinates over the streams in ``keep`` (B,S)
    bool: u uᵀ of u = r/|r·A·C| (B,S,P,R) where ``st.cov`` is (S,R,R), else y yᵀ of y (B,S,P,D) (``norm`` is
    |r·A·C|, :func:`_unwhitened`); freeze the whitener at the last burn-in iteration."""
    cov, count = st.cov, st.cov_count
    in_r = cov.shape[-1] == r.shape[-1] != y.shape[-1]
    x = r / norm if in_r else y
    if bool(keep.any()):
        # dropped streams become zero rows, which add exactly 0 to every scale's sum
        xk = (x if bool(keep.all()) else x * keep[:, :, None, None]).transpose(0, 1).flatten(1, 2).double()  # (S,BP,·)
        cov, count = cov + xk.transpose(1, 2) @ xk, count + keep.sum(0) * y.shape[2]
    new = replace(st, cov=cov, cov_count=count)
    if int(st.it) + 1 == cfg.warmup_it + cfg.burnin_it and bool((count > 0).all()):
        if in_r:
            w, top = wh.folded_whitener(cov, count, cfg.whiten_eps, cfg.pca_dim, wh.folded_map(st.in_map, cfg.center))
        else:
            w, top = wh.whitening_matrix(cov, count, cfg.whiten_eps, cfg.pca_dim)
            if cfg.center:
                w = w - w.mean(dim=1, keepdim=True)  # C·W in row form: the centring of x2 folded in
            w = w if st.in_map.numel() == 0 else st.in_map @ w
        new = replace(new, whitener=w, cov=torch.zeros(0, dtype=cov.dtype, device=cov.device))  # (S,R,D) or (S,R,k)
        if cfg.pca_dim:
            new = replace(new, gassom=restrict_bases(st.gassom, top), lift=top)
    return new


def restrict_bases(g: gassom.GassomState, top: Tensor) -> gassom.GassomState:
    """The bases (S,M,D,2) restricted to the span of V_k (S,D,k) and re-orthonormalised: (S,M,k,2), B_k = orth(V_kᵀB).
    Before the burn-in ends stage 2 has not learnt, so these are its random initial bases seen in k dimensions."""
    rows = g.bases.transpose(-1, -2) @ top[:, None]  # (S,M,2,k)
    return replace(g, bases=orthonormalise(rows.transpose(-1, -2)))


def stage2_step(
    cfg: Stage2Config, st: Stage2State, r: Tensor, learn_mask: Tensor | None = None,
) -> tuple[Stage2Output, Stage2State]:
    """Encode one frame of every patch stream and learn (Eq. 4; docs/tuning.md §9.4).

    Args:
        cfg: stage-2 settings.
        st: state at t-1 (not mutated).
        r: (B,S,P,R) raw stage-2 inputs, x2 = r·in_map (normalised here), e.g. x2 = [p(t); p_hat(t)] per
            patch (D = 1024).
        learn_mask: (B,) or (B,S) bool, streams whose sample may be learned from (False right after a reset);
            None = all.

    Returns:
        (output, new state). Bases change only in the learning phase, from envs that are in ``learn_mask``
        and not fresh.
    """
    out, learn = stage2_encode(cfg, st, r, learn_mask)
    return out, learn()


def stage2_encode(
    cfg: Stage2Config, st: Stage2State, r: Tensor, learn_mask: Tensor | None = None,
) -> tuple[Stage2Output, Callable[[], Stage2State]]:
    """:func:`stage2_step` in two parts: the output now, and the learning as a call that returns the new state.

    The output does not depend on the learning, so a caller may choose its action from it and learn while the
    world renders (docs/speed.md, "The render off the critical path"); ``stage2_encode(...)[1]()`` is exactly
    the state :func:`stage2_step` returns."""
    ph = phase(cfg, st)
    gcfg = gassom_config(cfg, st.gassom.bases.shape[2])
    if ph == "burnin":
        y, norm = _unwhitened(st, r, cfg.center)
    else:
        y = prepare_input(st, r, whitened=cfg.whiten and ph == "learn", center=cfg.center)
    proj = gassom.project(st.gassom, y)
    q = gassom.energy(proj)
    post, prior = _filter(gcfg, st, q)
    entropy, switch, wins = _diagnostics(st, post)

    def learn() -> Stage2State:
        new = st
        keep = ~st.fresh if learn_mask is None else (~st.fresh) & _per_scale(learn_mask, st.fresh.shape[1])
        if ph == "burnin":
            new = _burnin(cfg, st, y, r, norm, keep)
        elif ph == "learn" and cfg.learn and bool(keep.any()):
            new = replace(st, gassom=_learn(gcfg, st, y, proj, post, keep, prior, q))
        it = st.it + 1
        fresh = torch.zeros_like(st.fresh)
        if cfg.belief_reset_it > 0 and int(it) % cfg.belief_reset_it == 0:
            fresh = torch.ones_like(fresh)  # periodic restart of every chain (texture change, eye reset)
        return replace(new, belief=post, fresh=fresh, it=it, win_counts=st.win_counts + wins)

    return Stage2Output(energy=q, posterior=post, entropy=entropy, switch_rate=switch), learn


def _per_scale(mask: Tensor, n_scales: int) -> Tensor:
    """A (B,) per-env or (B,S) per-stream bool mask as (B,S)."""
    return mask[:, None].expand(-1, n_scales) if mask.dim() == 1 else mask


def _learn(gcfg: gassom.GassomConfig, st: Stage2State, y: Tensor, proj: Tensor, post: Tensor,
           keep: Tensor, prior: gassom.Prior | None = None, q: Tensor | None = None) -> gassom.GassomState:
    """The GASSOM step from the streams in ``keep`` (B,S) bool.

    All kept: one update with the EM step. One env (B = 1, e.g. independent trials along S): the scales that
    are not kept are masked out, so each scale learns exactly as it would alone. Several envs with some dropped:
    the envs with every scale kept learn, without the EM step, which needs a valid γ̂(t-1) for every stream."""
    if bool(keep.all()):
        return gassom.update(gcfg, st.gassom, y, proj, post, prev_belief=st.belief, prior=prior, q=q)
    if keep.shape[0] == 1:
        return gassom.update(gcfg, st.gassom, y, proj, post, prev_belief=st.belief, scale_mask=keep[0], prior=prior,
                             q=q)
    env = keep.all(1)
    if not bool(env.any()):
        return st.gassom
    return gassom.update(gcfg, st.gassom, y[env], proj[env], post[env], prev_belief=None,
                         q=None if q is None else q[env])


def reset_streams(st: Stage2State, mask: Tensor) -> Stage2State:
    """Mark the streams ``mask`` ((B,) per env or (B,S) per stream, bool) as broken: flat prior and no learning
    on their next step."""
    return replace(st, fresh=st.fresh | _per_scale(mask, st.fresh.shape[1]))


def reset_window(st: Stage2State) -> tuple[Tensor, Stage2State]:
    """Live-node count per scale (S,) (nodes that won at least once since the last call) and cleared counters."""
    live = (st.win_counts > 0).sum(-1)
    return live, replace(st, win_counts=torch.zeros_like(st.win_counts))


def stage2_report(cfg: Stage2Config, st: Stage2State) -> dict[str, Tensor | str]:
    """Health numbers for logging (docs/tuning.md §0 item 2, §6 item 6): overlap (S,), live nodes since the last
    :func:`reset_window` (S,), the phase and the learning step. The overlap costs a Gram product per scale."""
    return {
        "overlap": mean_overlap(st.gassom.bases), "live": (st.win_counts > 0).sum(-1),
        "phase": phase(cfg, st), "learn_step": st.gassom.step,
    }


def stage2_flops(n_scales: int, n_patches: int, dim: int, n_nodes: int, whitened: bool, learn: bool,
                 in_dim: int | None = None) -> int:
    """FLOP (multiply-add = 2) of one stage-2 step for one env in the learning phase: whitening (r·A·C·W with
    R = ``in_dim``, default D), projection, HMM prior, basis update and transition EM; ``dim`` is the dimension
    stage 2 learns in (k with ``pca_dim`` = k)."""
    bp, mk = n_patches, 2 * n_nodes
    f = 2 * bp * dim * mk + 2 * bp * n_nodes * n_nodes  # projection + HMM prior (γ̂ A)
    if whitened:
        f += 2 * bp * (dim if in_dim is None else in_dim) * dim
    if learn:
        # Σ x pᵀ, (I − λM)·Bᵀ, and the orthonormalisation's Gram matrices and L⁻¹·rows (4·D·2N each; the K × K
        # blocks M = Σ p pᵀ are O(BP·N) elementwise work, like the normalisations)
        f += 2 * bp * dim * mk + 2 * dim * mk * 2 + 8 * dim * mk
        f += 2 * bp * n_nodes * n_nodes  # transition EM: Γ̂(t−1)ᵀ(Γ̂(t) ⊘ Γ̂(t−1)A); Γ̂(t−1)A is the HMM prior's
    return n_scales * f


__all__ = [
    "Stage2Config", "Stage2Output", "Stage2State", "gassom_config", "init_stage2", "phase", "prepare_input",
    "reset_streams", "reset_window", "restrict_bases", "stage2_encode", "stage2_flops", "stage2_input", "stage2_report",
    "stage2_step",
]
