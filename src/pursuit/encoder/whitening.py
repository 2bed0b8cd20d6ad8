"""Encoder layer, stage 2's input whitening (docs/model.md §3.12): the whitening matrix from the burn-in's second
moments, folded with stage 2's fixed input map.

Stage 2's input is y = normalise(C·x2) with x2 = r·A: a raw input r (B,S,P,R), a fixed map A (S,R,D) and the
centring C. Write G = A·C (S,R,D), the "folded map". When A has fewer rows than columns (the predictive pathway's
612 × 1024, no prediction's 200 × 1024) every y lies in the R-dimensional row space of G, so the burn-in sums the
second moments of u = r/|r·G| (S,R,R), from which y = u·G, instead of those of y (S,D,D): (R/D)² of the
arithmetic per burn-in step. The whitener stage 2 applies is then made in those coordinates: with Gᵀ = Q·Rq (QR),
Qᵀ·cov(y)·Q = Rq·cov(u)·Rqᵀ = P·Λ·Pᵀ, and G·W = Rqᵀ·P·(Λ + f)^{-1/2}·Pᵀ·Qᵀ (the weight f^{-1/2} of the D − R
directions outside the span meets G's rows nowhere, so it drops out), which is A·C·W of the full form.
"""

from __future__ import annotations

import torch
from torch import Tensor


def folded_map(in_map: Tensor, center: bool) -> Tensor:
    """Row-form G = A·C (S,R,D) of an input map A (S,R,D): each row minus its mean when ``center``, else A."""
    return (in_map - in_map.mean(-1, keepdim=True)) if center else in_map


def sums_in_input(in_map: Tensor, dim: int, pca_dim: int) -> bool:
    """Whether the burn-in sums u uᵀ in the raw input's R coordinates (an input map with R < D rows, and pca_dim at
    most R) rather than y yᵀ in the D coordinates."""
    return in_map.numel() > 0 and in_map.shape[1] < dim and pca_dim <= in_map.shape[1]


def _eigen_weights(c: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """Eigenvectors (by ascending eigenvalue) of the covariance ``c`` (S,Z,Z) and their whitening weights
    (λ + f)^{-1/2} (S,Z), with the floor f = eps·max λ."""
    lam, vec = torch.linalg.eigh(c)
    lam = lam.clamp_min(0.0)
    return vec, (lam + eps * lam.amax(-1, keepdim=True) + 1e-30).rsqrt()


def _mean(cov: Tensor, count: Tensor) -> Tensor:
    return cov / count.clamp_min(1).to(cov.dtype).reshape(-1, 1, 1)


def whitening_matrix(cov: Tensor, count: Tensor, eps: float, k: int = 0) -> tuple[Tensor, Tensor]:
    """W = V (Λ + eps·max Λ)^{-1/2} Vᵀ from summed second moments (S,D,D) and counts (S,) (docs/tuning.md §9.4 (1));
    float32 (S,D,D). The overall scale of W is irrelevant: the whitened input is re-normalised to unit length.

    With ``k`` > 0 the top-k principal directions only: W_k = V_k (Λ_k + eps·max Λ)^{-1/2} (S,D,k), whose
    output z is the symmetric whitening's output in the coordinates of V_k: V_k·z = V_k V_kᵀ (W y).
    Stage 2 uses it for sums in the D coordinates (no input map, or one with R ≥ D rows, or a checkpoint written
    mid-burn-in before the sums moved to the input's coordinates); :func:`folded_whitener` otherwise.
    Returns (W, V_k (S,D,k) float32, or an empty tensor for k = 0).
    """
    vec, inv = _eigen_weights(_mean(cov, count), eps)
    if k:
        top = vec[..., -k:].flip(-1)  # (S,D,k), the largest first
        return (top * inv[..., -k:].flip(-1)[..., None, :]).to(torch.float32), top.to(torch.float32)
    return ((vec * inv[..., None, :]) @ vec.transpose(-1, -2)).to(torch.float32), torch.zeros(0, device=cov.device)


def folded_whitener(cov_u: Tensor, count: Tensor, eps: float, k: int, g: Tensor) -> tuple[Tensor, Tensor]:
    """G·W (S,R,D) float32 from the sums of u uᵀ (S,R,R) in the raw input's coordinates (y = u·G, module doc) and
    counts (S,), for the folded map G (S,R,D); with ``k`` > 0, G·W_k (S,R,k) and the top-k principal directions V_k
    (S,D,k) of y, the largest first. Equal, to round-off, to ``whitening_matrix`` of the sums of y yᵀ folded with G,
    in (R/D)² of its burn-in arithmetic. Returns (G·W, V_k float32 or an empty tensor for k = 0)."""
    q, rq = torch.linalg.qr(g.transpose(-1, -2).double())  # Gᵀ = Q·Rq: (S,D,R), (S,R,R)
    rot, inv = _eigen_weights(rq @ _mean(cov_u, count) @ rq.transpose(-1, -2), eps)  # Qᵀ·cov(y)·Q = P·Λ·Pᵀ
    gp = rq.transpose(-1, -2) @ rot  # (S,R,R): G·Q·P, the raw input's map to the eigen-coordinates
    if k:
        top = rot[..., -k:].flip(-1)
        return ((gp[..., -k:].flip(-1) * inv[..., -k:].flip(-1)[..., None, :]).to(torch.float32),
                (q @ top).to(torch.float32))
    return ((gp * inv[..., None, :]) @ (q @ rot).transpose(-1, -2)).to(torch.float32), torch.zeros(0, device=g.device)


__all__ = ["folded_map", "folded_whitener", "sums_in_input", "whitening_matrix"]
