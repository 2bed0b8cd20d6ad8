"""Encoder outputs: visual features phi_v (Eq. 5-6), the reward (Eq. 11-12) and proprioceptive features phi_p.

phi_v and the reward are pure functions of projections. phi_p needs normalisation statistics, kept as an explicit
state (running mean/variance with the guards of docs/tuning.md §6 item 2), which can also be frozen after a pre-simulation
(docs/model.md §5.2: "computed over the training data set").
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from pursuit.config import Validated, param
from pursuit.encoder.reductions import pair_sum

# Layout of phi_p (16): [theta_a (4), dtheta_a (4), ddtheta_a (4), theta_e (2), dtheta_e (2)].
PROPRIO_DIM = 16
# Columns of phi_p that form the predictor input u (12): [theta_a, dtheta_a, theta_e, dtheta_e] (docs/model.md §4).
PREDICTOR_INPUT_IDX = tuple(range(0, 8)) + tuple(range(12, 16))


def visual_features(energy2: Tensor) -> Tensor:
    """phi_v (Eq. 5-6): mean over patches of the squared stage-2 projection lengths, scales concatenated.

    Args:
        energy2: (B, S, P, M) squared lengths |p_{2,s,m,i}(t)|^2.

    Returns:
        (B, S*M) float32, fine scale first (512 in the paper); entries in [0, 1] for unit-norm stage-2 inputs.
    """
    return energy2.mean(dim=2).flatten(1)


def reward(p1: Tensor, p1_prev: Tensor) -> Tensor:
    """Eq. 11-12: r = -1/2 sum_s e_s, e_s = mean_i max_n |p_{1,s,n,i}(t) - p_{1,s,n,i}(t-1)|^2.

    It penalises any change of the stage-1 projections, so it is 0 for a stabilised (static) image.

    Args:
        p1, p1_prev: (B, S, P, N, 2) stage-1 projections at t and t-1.

    Returns:
        (B,) reward, <= 0 (>= -4 S/2 for unit-norm patches).
    """
    d = (p1 - p1_prev).square_()  # squared in place while contiguous: a product of strided halves is ~4x slower
    e = pair_sum(d).amax(dim=-1).mean(dim=-1)  # (B,S)
    return -0.5 * e.sum(dim=-1)


@dataclass(frozen=True, kw_only=True)
class NormConfig(Validated):
    """Guarded running z-score (docs/tuning.md §6 item 2), used for phi_p (and usable for phi_v)."""

    rate_floor: float = param(1e-3, low=0.0, high=1.0, low_open=True, doc="kappa: rate max(1/n, kappa)")
    warmup: int = param(50, low=0, doc="output 0 for the first n samples (statistics still unreliable)")
    clip: float = param(5.0, low=0.0, low_open=True, doc="clip the z-scores to +-clip")
    eps: float = param(1e-8, low=0.0, low_open=True, doc="variance floor")
    learn: bool = param(True, doc="keep updating (False: frozen statistics, e.g. from a pre-simulation)")
    whiten_every: int = param(0, low=0, doc="0: per-feature z-score; n > 0: also decorrelate (ZCA of the running "
                              "correlation matrix, recomputed every n samples; per-trial statistics only)")
    whiten_floor: float = param(1e-3, low=0.0, low_open=True, doc="eigenvalue floor of the whitening, relative to "
                                "the largest eigenvalue (directions below it are not blown up)")


@dataclass
class NormState:
    """Running statistics, shared by a batch: mean (D,), var (D,), count () int64 (samples seen, envs counted one
    by one); or one set per trial (:func:`init_norm` with ``n_trials``): mean (B, D), var (B, D), count (B,).

    With whitening (``NormConfig.whiten_every`` > 0, per trial only) also the running covariance cov (B, D, D) and
    the whitening matrix whitener (B, D, D) last computed from it; both are None otherwise."""

    mean: Tensor
    var: Tensor
    count: Tensor
    cov: Tensor | None = None
    whitener: Tensor | None = None


def init_norm(dim: int, device: str | torch.device = "cpu", n_trials: int | None = None) -> NormState:
    """Empty statistics for a D-dimensional feature: shared by the rows of a batch, or one set per trial."""
    lead = () if n_trials is None else (n_trials,)
    return NormState(
        mean=torch.zeros(*lead, dim, device=device), var=torch.ones(*lead, dim, device=device),
        count=torch.zeros(lead, dtype=torch.int64, device=device),
    )


def update_norm(cfg: NormConfig, st: NormState, x: Tensor) -> NormState:
    """Fold a batch x (B, D) into the statistics with rate max(1/n, kappa) per sample (exact mean at first).

    The B rows are applied as one step with the batch mean (rate min(1, B·rate)), which equals the per-sample
    rule when the rate is 1/n. Per-trial statistics (mean (B, D)) take one sample per trial instead.
    """
    if not cfg.learn:
        return st
    if st.mean.dim() == 2:  # one trial per row: the single-sample rule of the shared case, row by row
        n = st.count + 1
        rate = torch.clamp(1.0 / n.to(x.dtype), min=min(1.0, cfg.rate_floor))[:, None]
        diff = x - st.mean
        var = (1 - rate) * st.var + rate * (0.0 + (1 - rate) * diff.square())
        var = torch.where((st.count == 0)[:, None], torch.zeros_like(var), var)
        new = NormState(mean=st.mean + rate * diff, var=var, count=n)
        return _update_whitening(cfg, st, new, rate, diff) if cfg.whiten_every > 0 else new
    if cfg.whiten_every > 0:
        raise ValueError("whitening needs per-trial statistics (init_norm(..., n_trials=B))")
    b = x.shape[0]
    n = st.count + b
    rate = torch.clamp(b / n.to(x.dtype), min=min(1.0, b * cfg.rate_floor))
    diff = x.mean(0) - st.mean
    mean = st.mean + rate * diff
    batch_var = x.var(0, unbiased=False) if b > 1 else torch.zeros_like(mean)
    var = (1 - rate) * st.var + rate * (batch_var + (1 - rate) * diff.square())
    first = st.count == 0  # the initial var = 1 is a placeholder, not a sample
    var = torch.where(first, batch_var, var)
    return NormState(mean=mean, var=var, count=n)


def _update_whitening(cfg: NormConfig, old: NormState, new: NormState, rate: Tensor, diff: Tensor) -> NormState:
    """Fold one sample per trial into the running covariance (the same rate as the variance), and every
    ``whiten_every`` samples recompute the ZCA whitener W = U (Λ + floor·max Λ)^(-1/2) Uᵀ diag(σ)^(-1) of the
    correlation matrix R = U Λ Uᵀ (float64 eigen-decomposition per trial)."""
    b, d = diff.shape
    cov = old.cov if old.cov is not None else torch.zeros(b, d, d, dtype=diff.dtype, device=diff.device)
    # (1 - r)·cov + r(1 - r)·diff diffᵀ as one fused pass per trial (addr), so that a trial's arithmetic does not
    # depend on the batch: at D = 512 this update was most of the normaliser's time (docs/speed.md, "The feature
    # normaliser's covariance")
    updated = torch.empty_like(cov)
    for i, r in enumerate(rate[:, 0].tolist()):  # over trials (B), not features
        torch.addr(cov[i], diff[i], diff[i], beta=1.0 - r, alpha=r * (1.0 - r), out=updated[i])
    cov = updated
    if bool((old.count == 0).any()):
        cov = torch.where((old.count == 0)[:, None, None], torch.zeros_like(cov), cov)
    whitener = old.whitener
    due = (new.count % cfg.whiten_every == 0) & (new.count > 0)
    if bool(due.any()):
        fresh = zca_whitener(cov, cfg.whiten_floor, cfg.eps)
        whitener = fresh if whitener is None else torch.where(due[:, None, None], fresh, whitener)
    return replace(new, cov=cov, whitener=whitener)


def zca_whitener(cov: Tensor, floor: float, eps: float) -> Tensor:
    """(B, D, D) ZCA whitening matrices of the correlation matrices of ``cov`` (B, D, D), acting on x - mean.

    ZCA (not PCA) whitening: W is a smooth function of the covariance, so a recomputed W changes the actor's inputs
    gradually instead of rotating or flipping them."""
    out = torch.empty_like(cov)
    for b in range(cov.shape[0]):  # one trial at a time (once per whiten_every samples): a trial's W never depends
        c = cov[b].double()        # on the trials batched beside it
        sd = (torch.diagonal(c) + eps).sqrt()
        ev, u = torch.linalg.eigh(c / (sd[:, None] * sd[None, :]))
        scale = (ev.clamp_min(0) + floor * ev.max()).rsqrt()
        out[b] = ((u * scale) @ u.T / sd[None, :]).to(cov.dtype)
    return out


def normalise(cfg: NormConfig, st: NormState, x: Tensor) -> Tensor:
    """Guarded z-score of x (B, D): (x - mean)/sqrt(var + eps), clipped to +-clip, 0 during the warm-up; with
    whitening, once a whitener exists, W·(x - mean) clipped instead (decorrelated, unit variance)."""
    if cfg.whiten_every > 0 and st.whitener is not None:
        z = (st.whitener * (x - st.mean)[:, None, :]).sum(-1).clamp(-cfg.clip, cfg.clip)
    else:
        z = ((x - st.mean) / (st.var + cfg.eps).sqrt()).clamp(-cfg.clip, cfg.clip)
    count = st.count[:, None] if st.count.dim() == 1 else st.count
    return torch.where(count >= cfg.warmup, z, torch.zeros_like(z))


def proprio_features(cfg: NormConfig, st: NormState, raw: Tensor) -> tuple[Tensor, Tensor, NormState]:
    """phi_p (B, 16) and the predictor input u (B, 12) from the raw vector (B, 16); updates the statistics first.

    Returns:
        (phi_p, u, new statistics).
    """
    st = update_norm(cfg, st, raw)
    phi_p = normalise(cfg, st, raw)
    return phi_p, phi_p.index_select(1, _predictor_input_index(phi_p.device)), st


@functools.lru_cache(maxsize=8)
def _predictor_input_index(device: torch.device) -> Tensor:
    """:data:`PREDICTOR_INPUT_IDX` as an index tensor on ``device``: index_select with it takes 2 µs, indexing with
    the Python list 10 µs (it builds the index anew at every call)."""
    return torch.tensor(PREDICTOR_INPUT_IDX, device=device)


def freeze(st: NormState) -> NormState:
    """A copy of the statistics (pair with ``NormConfig(learn=False)`` to stop updating them)."""
    return replace(st, mean=st.mean.clone(), var=st.var.clone(), count=st.count.clone())


__all__ = [
    "NormConfig", "NormState", "PREDICTOR_INPUT_IDX", "PROPRIO_DIM", "freeze", "init_norm", "normalise",
    "proprio_features", "reward", "update_norm", "visual_features",
]
