"""Planted ground truth for GASSOM tests: data from the generative model (docs/model.md §3.2) with known
subspaces and a known slow Markov chain."""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from pursuit.encoder import geometry


def planted_model(n: int, d: int, k: int, gen: torch.Generator, self_p: float = 0.95):
    """Random orthonormal subspaces (N,D,K) and a row-stochastic A (N,N) with self-transition ``self_p``."""
    bases = geometry.orthonormalise(torch.randn(n, d, k, generator=gen))
    a = torch.full((n, n), (1.0 - self_p) / (n - 1))
    a.fill_diagonal_(self_p)
    return bases, a


def sample(bases, a, n_streams: int, n_steps: int, gen: torch.Generator, sigma_w=1.0, sigma_n=0.1):
    """(T, P, D) unit-norm observations and (T, P) latent nodes; x = B_z w + B_z^⊥ n, then x/‖x‖."""
    n, d, k = bases.shape
    z = torch.randint(n, (n_streams,), generator=gen)
    xs, zs = [], []
    for _ in range(n_steps):  # the chain itself is sequential; vectorised over streams
        w = torch.randn(n_streams, k, generator=gen) * sigma_w
        noise = torch.randn(n_streams, d, generator=gen) * sigma_n
        b = bases[z]  # (P,D,K)
        noise = noise - (b @ (b.transpose(1, 2) @ noise[..., None]))[..., 0]
        x = (b @ w[..., None])[..., 0] + noise
        xs.append(x / x.norm(dim=-1, keepdim=True))
        zs.append(z)
        z = torch.multinomial(a[z], 1, generator=gen)[:, 0]
    return torch.stack(xs), torch.stack(zs)


def principal_angles_deg(b1: torch.Tensor, b2: torch.Tensor) -> torch.Tensor:
    """Principal angles (degrees) between the column spaces of (D,K) orthonormal b1, b2."""
    s = torch.linalg.svdvals(b1.T.double() @ b2.double()).clamp(-1, 1)
    return torch.rad2deg(torch.arccos(s))


def match(learned: torch.Tensor, planted: torch.Tensor) -> np.ndarray:
    """Hungarian matching of planted to learned nodes by subspace overlap: perm[i] = learned node of planted i."""
    ov = torch.einsum("idk,jdl->ijkl", planted.double(), learned.double()).pow(2).sum((2, 3))
    rows, cols = linear_sum_assignment(-ov.numpy())
    return cols[np.argsort(rows)]
