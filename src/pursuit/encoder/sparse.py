"""Sparse-coding visual pathway (Fig. 11D, docs/model.md §7.2): replaces stage 2 + predictor in the comparison.

Each patch pair [x(t-1); x(t)] (two normalised 10x10 patches, 200-d) is coded by matching pursuit with 10 atoms
of a 256-atom dictionary per scale, learned online (AEC code ``SparseCoding.m``: D += η mean_i r_i a_iᵀ, then
unit columns). Features: mean squared coefficient per atom, both scales -> 512, like phi_v (Eq. 5-6).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from pursuit.config import Validated, param
from pursuit.encoder.reductions import argmax_last, numpy_can_take


@dataclass(frozen=True, kw_only=True)
class SparseConfig(Validated):
    """Sparse coder settings (AEC code values, docs/model.md §7.2)."""

    n_atoms: int = param(256, low=1, doc="dictionary size per scale (256 keeps phi_v 512-d)")
    n_active: int = param(10, low=1, doc="matching-pursuit steps per patch (Basis_num_used = 10)")
    lr: float = param(0.2, low=0.0, doc="dictionary step η (Shi-lab pursuit setting)")
    learn: bool = param(True, doc="update the dictionary online")


@dataclass
class SparseState:
    """Dictionary (S, D=200, K) with unit-norm columns, and the update counter () int64."""

    dictionary: Tensor
    step: Tensor


class SparseOutput(NamedTuple):
    """One step's results."""

    coef: Tensor  # (B,S,P,K) matching-pursuit coefficients a
    residual: Tensor  # (B,S,P,D) x - D a
    features: Tensor  # (B, S*K) mean_i a_ik^2


def init_sparse(cfg: SparseConfig, n_scales: int, dim: int, gen: torch.Generator,
                device: str | torch.device = "cpu") -> SparseState:
    """Dictionary U(-0.5, 0.5), columns normalised (AEC init); ``dim`` = 200 for two 10x10 patches."""
    d = torch.rand(n_scales, dim, cfg.n_atoms, generator=gen, device=device) - 0.5
    return SparseState(dictionary=d / d.norm(dim=1, keepdim=True),
                       step=torch.zeros(n_scales, dtype=torch.int64, device=device))


def patch_pairs(x: Tensor, x_prev: Tensor) -> Tensor:
    """Spatio-temporal input (B,S,P,200) = [x(t-1); x(t)] from normalised patches (B,S,P,100) each."""
    return torch.cat([x_prev, x], dim=-1)


def matching_pursuit(dictionary: Tensor, x: Tensor, n_active: int) -> Tensor:
    """Exact matching pursuit in correlation space with the Gram matrix (docs/model.md §7.2).

    c = Dᵀx; repeat n_active times: j = argmax|c|; a_j += c_j; c -= c_j G[:, j]. An atom may be picked twice.
    On a CPU (float, no autograd) the pursuit steps run in NumPy on the same buffers: its passes over the
    (S·R, K) correlations cost a third less than torch's dispatch per step (docs/speed.md, "Stop 41"); the
    arithmetic is the same, so both paths give the same coefficients bit for bit (tested).

    Args:
        dictionary: (S, D, K) unit-norm columns.
        x: (S, R, D) rows to code (R = B·P).
        n_active: number of pursuit steps.

    Returns:
        (S, R, K) coefficients a.
    """
    c = x @ dictionary  # (S,R,K), ours: updated in place below
    gram = dictionary.transpose(1, 2) @ dictionary  # (S,K,K), symmetric: row j is G[:, j]
    picks, coefs = (_pursuit_steps_numpy if numpy_can_take(c) else _pursuit_steps)(c, gram, n_active)
    # a_j += c_j in pursuit order, in one pass (scatter_add accumulates along the index in order), into c's memory:
    # the residual correlations are not needed after the pursuit
    return c.zero_().scatter_add_(-1, picks, coefs)


def _pursuit_steps(c: Tensor, gram: Tensor, n_active: int) -> tuple[Tensor, Tensor]:
    """The pursuit on correlations c (S,R,K) (updated in place) with Gram matrices (S,K,K): the picked atoms
    (S,R,n_active) int64 and their coefficients (S,R,n_active), in pursuit order."""
    s, r, k = c.shape
    gram_rows = gram.reshape(s * k, k)  # the Gram matrices' rows
    row_offset = (torch.arange(s, device=c.device) * k).view(s, 1, 1)
    picks, coefs = [], []
    magnitude = torch.empty_like(c)  # |c| and the picked Gram rows: one buffer each for all steps
    rows = torch.empty(s * r, k, dtype=c.dtype, device=c.device)
    for _ in range(n_active):  # loops over pursuit steps only; all scales and patches at once
        j = argmax_last(torch.abs(c, out=magnitude), keepdim=True)  # (S,R,1)
        cj = c.gather(-1, j)
        picks.append(j)
        coefs.append(cj)
        # G[j, :] (G symmetric) by whole rows: index_select is ~9x faster than an element-wise gather here
        torch.index_select(gram_rows, 0, (j + row_offset).flatten(), out=rows)
        c.sub_(rows.view(s, r, k).mul_(cj))  # in the rows' buffer; not addcmul_: its fused multiply-add rounds differently
    return torch.cat(picks, -1), torch.cat(coefs, -1)


def _pursuit_steps_numpy(c: Tensor, gram: Tensor, n_active: int) -> tuple[Tensor, Tensor]:
    """:func:`_pursuit_steps` in NumPy on the CPU tensors' memory (and one torch product, below): the same
    operations in the same order."""
    s, r, k = c.shape
    corr = c.numpy().reshape(s * r, k)  # a view: c is updated in place, as in the torch form
    gram_rows = gram.numpy().reshape(s * k, k)
    row_offset = np.repeat(np.arange(s) * k, r)  # (S·R,) where each row's scale begins in gram_rows
    row_start = np.arange(s * r) * k  # (S·R,) where each row begins in the flat correlations
    flat = corr.reshape(-1)  # a view
    magnitude, rows = np.empty_like(corr), np.empty_like(corr)
    picks = np.empty((n_active, s * r), np.int64)
    coefs = np.empty((n_active, s * r), corr.dtype)
    at = np.empty(s * r, np.int64)  # the gathers' indices, one buffer for all steps
    # the product with each row's coefficient in torch, on the same memory: NumPy's multiply by a (S·R, 1) column
    # (a stride-0 broadcast) takes twice its full-array time, torch's half of NumPy's (6.5 against 12.4 µs here);
    # an elementwise float32 product rounds the same in both
    rows_t, coef_cols = torch.from_numpy(rows), torch.from_numpy(coefs).unsqueeze(-1).unbind(0)
    for step in range(n_active):
        j = np.abs(corr, out=magnitude).argmax(-1)  # the first maximum, a NaN counting as the maximum (as torch)
        picks[step] = j
        # the indices are in range by construction: "clip" skips the bounds check that makes "raise" copy via a
        # temporary (7 against 19 µs for the rows); a flat take also replaces corr[every, j]'s two-index gather
        np.take(flat, np.add(j, row_start, out=at), out=coefs[step], mode="clip")
        np.take(gram_rows, np.add(j, row_offset, out=at), axis=0, out=rows, mode="clip")
        rows_t.mul_(coef_cols[step])
        np.subtract(corr, rows, out=corr)
    as_steps = (s, r, n_active)
    return torch.from_numpy(picks.T.reshape(as_steps)), torch.from_numpy(coefs.T.reshape(as_steps))


def sparse_step(cfg: SparseConfig, st: SparseState, z: Tensor,
                learn_mask: Tensor | None = None) -> tuple[SparseOutput, SparseState]:
    """Code patch pairs z (B,S,P,D) and take one dictionary step D += η mean_i r_i a_iᵀ (then unit columns).

    Args:
        cfg: settings.
        st: state (not mutated).
        z: (B,S,P,D) inputs from :func:`patch_pairs`.
        learn_mask: (B,) bool envs or (B,S) bool streams whose samples are learned from; None = all. A scale
            without any keeps its dictionary and step exactly (the S axis may hold independent trials).
    """
    b, s, p, d = z.shape
    zs = z.transpose(0, 1).reshape(s, b * p, d)
    a = matching_pursuit(st.dictionary, zs, cfg.n_active)  # (S,BP,K)
    r = zs - a @ st.dictionary.transpose(1, 2)
    coef = a.view(s, b, p, -1).transpose(0, 1)
    out = SparseOutput(coef=coef, residual=r.view(s, b, p, d).transpose(0, 1),
                       features=coef.square().mean(dim=2).flatten(1))
    if not cfg.learn:
        return out, st
    # every sample learns (the usual case): no mask arithmetic and no host reads beyond this one
    every = learn_mask is None or bool(learn_mask.all())
    if not every:
        w = learn_mask.to(z.dtype)
        w = w[:, None].expand(-1, s) if w.dim() == 1 else w
        learns = w.sum(0) > 0  # (S,)
        if not bool(learns.any()):
            return out, st
    if every or b == 1:
        # every sample of a learning scale weighs 1/(B·P) (with one env, a scale either learns or keeps its
        # dictionary below): the weight goes into the step, and the step is one fused product-add, the same for a
        # trial whatever the trials beside it (docs/speed.md, "Stop 42"; the weighted form's result to float32
        # round-off, tested)
        dd = torch.baddbmm(st.dictionary, r.transpose(1, 2), a, alpha=cfg.lr / (b * p))  # (S,D,K)
    else:
        w = (w / (w.sum(0) * p).clamp_min(1.0)).transpose(0, 1).repeat_interleave(p, dim=1)  # (S,BP) patch-mean weights
        dd = st.dictionary + cfg.lr * (r * w[..., None]).transpose(1, 2) @ a  # (S,D,K)
    # unit columns; the norm over the middle axis as a sum of squares: torch's norm kernel there is 3-5x slower
    dd = dd / dd.square().sum(1, keepdim=True).sqrt_().clamp_min(1e-12)
    if every:
        return out, replace(st, dictionary=dd, step=st.step + 1)
    if not bool(learns.all()):
        dd = torch.where(learns[:, None, None], dd, st.dictionary)
    return out, replace(st, dictionary=dd, step=st.step + learns.to(st.step.dtype))


def recon_reward(z: Tensor, residual: Tensor) -> Tensor:
    """AEC reconstruction reward r = -Σ_s |R_s|²_F / |X_s|²_F per env, (B,S,P,D) x2 -> (B,) (option 'sc_recon')."""
    return -(residual.square().sum(dim=(2, 3)) / z.square().sum(dim=(2, 3)).clamp_min(1e-12)).sum(-1)


def sparse_flops(n_scales: int, n_patches: int, dim: int, n_atoms: int, n_active: int, learn: bool) -> int:
    """Arithmetic of one step for one env: correlations, Gram, pursuit updates, reconstruction, dictionary step."""
    f = 2 * n_patches * dim * n_atoms + 2 * dim * n_atoms * n_atoms + n_active * 2 * n_patches * n_atoms
    f += 2 * n_patches * n_atoms * dim  # residual
    if learn:
        f += 2 * n_patches * dim * n_atoms + 3 * dim * n_atoms
    return n_scales * f


__all__ = [
    "SparseConfig", "SparseOutput", "SparseState", "init_sparse", "matching_pursuit", "patch_pairs",
    "recon_reward", "sparse_flops", "sparse_step",
]
