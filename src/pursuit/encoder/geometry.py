"""GASSOM's geometry (encoder layer): the square lattice the nodes sit on, and the orthonormal subspace bases.

Both are used by :mod:`pursuit.encoder.gassom` (neighbourhoods, the fixed transition prior, the basis update) and by
tools that make or inspect bases. docs/model.md §3 is the specification.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor


def lattice(n_nodes: int, device: str | torch.device = "cpu") -> Tensor:
    """Node positions (N,2) float32 on the square lattice, node n at (n // side, n % side) (row-major, as Fig. 4)."""
    side = math.isqrt(n_nodes)
    idx = torch.arange(n_nodes, device=device)
    return torch.stack([idx // side, idx % side], dim=-1).to(torch.float32)


def lattice_dist2(n_nodes: int, device: str | torch.device = "cpu") -> Tensor:
    """Squared lattice distances (N,N) float32 between all node pairs (cached; treat as read-only)."""
    return lattice_distance_table(n_nodes, str(torch.device(device)))[0]


@functools.lru_cache(maxsize=16)
def lattice_distance_table(n_nodes: int, device: str) -> tuple[Tensor, Tensor, Tensor]:
    """Squared distances (N,N) float32, the same as int64 indexes, and the float32 values 0..max they index."""
    pos = lattice(n_nodes, device)
    d2 = (pos[:, None, :] - pos[None, :, :]).pow(2).sum(-1)
    return d2, d2.to(torch.int64), torch.arange(int(d2.max()) + 1, device=device, dtype=torch.float32)


def orthonormalise(b: Tensor) -> Tensor:
    """Orthonormalise each node's K columns: (...,D,K) -> (...,D,K), same result as Gram–Schmidt [docs/model.md §3.4].

    Cholesky QR: Q = B·L⁻ᵀ with L Lᵀ = BᵀB. This is Gram–Schmidt's Q (unique for a positive diagonal of R),
    computed with one Gram pass and one K×K-times-rows pass instead of 2K strided passes. Its float32
    orthogonality error grows like eps·cond(B)², so a second sweep runs when the input was far from
    orthonormal (max |BᵀB − I| > 0.05; never for the small steps of normal learning, which keep cond ≈ 1).
    The second sweep is applied per node, so a node's result never depends on the other nodes (or trials).
    The result is a transposed view of a contiguous (...,K,D) tensor (see :class:`GassomState`)."""
    rows, far = _chol_qr_rows(b.transpose(-1, -2))  # (...,K,D), far (...)
    if bool(far.any()):
        again, _ = _chol_qr_rows(rows)
        rows = torch.where(far[..., None, None], again, rows)
    return rows.transpose(-1, -2)


def _chol_qr_rows(rows: Tensor) -> tuple[Tensor, Tensor]:
    """One Cholesky-QR sweep on (...,K,D) row vectors: rows ← L⁻¹ rows with L Lᵀ = rows rowsᵀ.

    Returns the new rows and (...) bool: whether each input Gram matrix was far from the identity."""
    k = rows.shape[-2]
    gram = rows @ rows.transpose(-1, -2)  # (...,K,K)
    eye = torch.eye(k, dtype=rows.dtype, device=rows.device)
    far = (gram - eye).abs().amax(dim=(-2, -1)) > 0.05
    # a tiny jitter keeps Cholesky defined for (near-)degenerate columns; normal inputs are unaffected
    jitter = 1e-12 + 1e-7 * gram.diagonal(dim1=-2, dim2=-1).sum(-1)[..., None, None]
    if k == 2:  # closed-form L⁻¹ (batched LAPACK costs more than the arithmetic for 2 x 2 blocks)
        g = gram + jitter * eye
        l00 = g[..., 0, 0].sqrt()
        l10 = g[..., 1, 0] / l00
        i00, i11 = l00.reciprocal(), (g[..., 1, 1] - l10 * l10).clamp_min(1e-30).rsqrt()
        inv = torch.stack([i00, torch.zeros_like(i00), -l10 * i00 * i11, i11], dim=-1).unflatten(-1, (2, 2))
        return inv @ rows, far
    chol, _ = torch.linalg.cholesky_ex(gram + jitter * eye)
    inv = torch.linalg.solve_triangular(chol, eye.expand_as(gram), upper=False)
    return inv @ rows, far


def weighted_outer_sum(wc: Tensor, pc: Tensor) -> Tensor:
    """λ M_i = Σ_k λ W_ki p_ki p_kiᵀ from wc = λ W p and pc = p, both (S,BP,N,K): (S·N,K,K).

    For K = 2 the three distinct entries of the symmetric M as contiguous products summed over the BP samples: the
    (K x BP)(BP x K) product per (s, n) needs both factors permuted into copies first, 5.6 x the time at the paper's
    sizes (docs/speed.md, "The learner's changes at stop 38"). Equal to it to float32 round-off (tested)."""
    s, _, n, k = pc.shape
    if k != 2:
        return torch.bmm(wc.permute(0, 2, 3, 1).reshape(s * n, k, -1), pc.permute(0, 2, 1, 3).reshape(s * n, -1, k))
    diagonal = (wc * pc).sum(1)  # (S,N,2): M_00, M_11
    off = (wc[..., 0] * pc[..., 1]).sum(1)  # (S,N): M_01 = M_10
    return torch.stack([diagonal[..., 0], off, off, diagonal[..., 1]], -1).view(s * n, 2, 2)
