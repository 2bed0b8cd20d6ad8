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


def input_span(in_map: Tensor, center: bool, pca_dim: int) -> Tensor | None:
    """Orthonormal columns (S,D,R) that contain every burn-in sample y = normalise(C·x2), x2 = r·A, when the fixed
    input map A (S,R,D) has fewer rows than columns: the row space of A·C, by a QR decomposition. None where it would
    not shrink the eigenproblem (no input map, R ≥ D, or pca_dim above R)."""
    if not sums_in_input(in_map, in_map.shape[-1], pca_dim):
        return None
    return torch.linalg.qr(folded_map(in_map, center).transpose(-1, -2).double()).Q


def _eigen_weights(c: Tensor, eps: float) -> tuple[Tensor, Tensor, Tensor]:
    """Eigenvalues (ascending) and vectors of the covariance ``c`` (S,Z,Z), and the whitening weights
    (λ + f)^{-1/2} with the floor f = eps·max λ (S,1)."""
    lam, vec = torch.linalg.eigh(c)
    lam = lam.clamp_min(0.0)
    floor = eps * lam.amax(-1, keepdim=True) + 1e-30
    return vec, (lam + floor).rsqrt(), floor


def _mean(cov: Tensor, count: Tensor) -> Tensor:
    return cov / count.clamp_min(1).to(cov.dtype).reshape(-1, 1, 1)


def whitening_matrix(cov: Tensor, count: Tensor, eps: float, k: int = 0,
                     span: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """W = V (Λ + eps·max Λ)^{-1/2} Vᵀ from summed second moments (S,D,D) and counts (S,) (docs/tuning.md §9.4 (1));
    float32 (S,D,D). The overall scale of W is irrelevant: the whitened input is re-normalised to unit length.

    With ``k`` > 0 the top-k principal directions only: W_k = V_k (Λ_k + eps·max Λ)^{-1/2} (S,D,k), whose
    output z is the symmetric whitening's output in the coordinates of V_k: V_k·z = V_k V_kᵀ (W y).

    ``span`` (S,D,Z) with orthonormal columns that contain every sample (Z < D; k ≤ Z): the eigenproblem is solved
    in those Z dimensions, cov = Q (Qᵀ cov Q) Qᵀ with Q = ``span``, and the other D − Z eigenvalues are 0, so
    W = Q P (Λ + f)^{-1/2} Pᵀ Qᵀ + f^{-1/2} (I − Q Qᵀ), f = eps·max Λ: the same W in (Z/D)³ of the eigensolver's
    arithmetic (docs/speed.md, "The burn-in's eigenproblem in the input's span").
    Returns (W, V_k (S,D,k) float32, or an empty tensor for k = 0).
    """
    c = _mean(cov, count)
    if span is None:
        vec, inv, floor = _eigen_weights(c, eps)
    else:
        q = span.to(c.dtype)
        rot, inv, floor = _eigen_weights(q.transpose(-1, -2) @ c @ q, eps)  # (S,Z,Z), (S,Z)
        vec = q @ rot  # (S,D,Z): the eigenvectors of every non-zero eigenvalue
    if k:
        top = vec[..., -k:].flip(-1)  # (S,D,k), the largest first
        return (top * inv[..., -k:].flip(-1)[..., None, :]).to(torch.float32), top.to(torch.float32)
    if span is None:
        w = (vec * inv[..., None, :]) @ vec.transpose(-1, -2)
    else:  # the D − Z directions outside the span have eigenvalue 0, so their weight is floor^{-1/2}
        null = floor.rsqrt()  # (S,1)
        w = (vec * (inv - null)[..., None, :]) @ vec.transpose(-1, -2)
        w = w + null[..., None] * torch.eye(w.shape[-1], dtype=w.dtype, device=w.device)
    return w.to(torch.float32), torch.zeros(0, device=cov.device)


def folded_whitener(cov_u: Tensor, count: Tensor, eps: float, k: int, g: Tensor) -> tuple[Tensor, Tensor]:
    """G·W (S,R,D) float32 from the sums of u uᵀ (S,R,R) in the raw input's coordinates (y = u·G, module doc) and
    counts (S,), for the folded map G (S,R,D); with ``k`` > 0, G·W_k (S,R,k) and the top-k principal directions V_k
    (S,D,k) of y, the largest first. Equal, to round-off, to ``whitening_matrix`` of the sums of y yᵀ folded with G,
    in (R/D)² of its burn-in arithmetic. Returns (G·W, V_k float32 or an empty tensor for k = 0)."""
    q, rq = torch.linalg.qr(g.transpose(-1, -2).double())  # Gᵀ = Q·Rq: (S,D,R), (S,R,R)
    rot, inv, _ = _eigen_weights(rq @ _mean(cov_u, count) @ rq.transpose(-1, -2), eps)  # Qᵀ·cov(y)·Q = P·Λ·Pᵀ
    gp = rq.transpose(-1, -2) @ rot  # (S,R,R): G·Q·P, the raw input's map to the eigen-coordinates
    if k:
        top = rot[..., -k:].flip(-1)
        return ((gp[..., -k:].flip(-1) * inv[..., -k:].flip(-1)[..., None, :]).to(torch.float32),
                (q @ top).to(torch.float32))
    return ((gp * inv[..., None, :]) @ (q @ rot).transpose(-1, -2)).to(torch.float32), torch.zeros(0, device=g.device)


__all__ = ["folded_map", "folded_whitener", "input_span", "sums_in_input", "whitening_matrix"]
