"""GASSOM health diagnostics (encoder layer; used by stage-1 acceptance, stage-2 monitoring and reports).

docs/tuning.md §0, §9.2, §10: subspace overlap, trace concentration of Σ_n B_n B_nᵀ, per-node orientation, spatial
frequency and quadrature phase (2-D DFT peak of the 10×10 basis vectors) and orientation KL from uniform. All
vectorised over nodes; inputs are torch tensors. The posterior entropy, winner switches and live nodes of stage 2
are counted inside its step (``stage2._diagnostics``, ``stage2.reset_window``).

Basis vectors are images flattened row-major (y, x), as ``stage1.patches`` builds them. Orientation is the
direction of the wave vector (fx, fy), in degrees in [0, 180), with x along columns and y along rows.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def pair_overlaps(bases: Tensor) -> Tensor:
    """All pairwise overlaps ‖B_iᵀB_j‖²_F / K: (N,D,K) -> (N,N). 0 = orthogonal subspaces, 1 = identical.

    Random K-dim subspaces of R^D give K/D on average (0.02 for K = 2, D = 100)."""
    n, d, k = bases.shape
    rows = bases.transpose(-1, -2).reshape(n * k, d)
    g = (rows @ rows.T).view(n, k, n, k)
    return g.pow(2).sum((1, 3)) / k


def mean_overlap(bases: Tensor) -> Tensor:
    """Mean of :func:`pair_overlaps` over node pairs i != j: (...,N,D,K) -> (...), e.g. per scale.

    Random K-dim pairs in D dims give ~K/D (docs/tuning.md §9.2). One (NK x D)(D x NK) product per leading index:
    call it for logging, not every iteration."""
    *lead, n, d, k = bases.shape
    rows = bases.transpose(-1, -2).reshape(-1, n * k, d)
    gram = (rows @ rows.transpose(1, 2)).view(-1, n, k, n, k).square().sum(dim=(2, 4)) / k  # (L,N,N)
    off = gram.sum(dim=(1, 2)) - gram.diagonal(dim1=1, dim2=2).sum(-1)
    return (off / (n * (n - 1))).reshape(lead)


def trace_share(bases: Tensor, tops: tuple[int, ...] = (2, 10)) -> dict[int, float]:
    """Share of trace(Σ_n B_n B_nᵀ) held by its top eigen-directions (docs/tuning.md §9.2, §10 "K2", "K10").

    bases (N,D,K) -> {top: share}. An isotropic set gives top/D; a redundant set concentrates."""
    n, d, k = bases.shape
    rows = bases.transpose(-1, -2).reshape(n * k, d).to(torch.float64)
    ev = torch.linalg.eigvalsh(rows.T @ rows).flip(0)
    return {t: float(ev[:t].sum() / ev.sum()) for t in tops}


def dft_peaks(bases: Tensor, patch_px: int = 10, n_fft: int = 40) -> dict[str, Tensor]:
    """Per node: peak of the summed power |F1|²+|F2|² of the pair's zero-padded 2-D DFTs.

    Zero-padding to ``n_fft`` refines the peak beyond the coarse 10×10 grid (which can only represent
    0°/45°/90°/135° at the lowest frequency); each vector's mean is removed and frequencies below
    1/(2·patch_px) are excluded, so the envelope's near-DC leakage cannot win.

    Args:
        bases: (N,D,K) with D = patch_px², K ≥ 2 (the first two columns are used).
        patch_px: side of the square patch.
        n_fft: DFT size per axis (≥ patch_px).

    Returns:
        dict of (N,) tensors: ``sf`` (cycles/px), ``orientation_deg`` in [0,180), ``phase_deg`` (|phase
        difference| between the two columns at the peak, in [0,180]), ``power_share`` (peak bin's share of the
        total power, ×2 for its conjugate bin).
    """
    n = bases.shape[0]
    img = bases[..., :2].permute(0, 2, 1).reshape(n, 2, patch_px, patch_px).to(torch.float64)
    img = img - img.mean((-2, -1), keepdim=True)
    f = torch.fft.fft2(img, s=(n_fft, n_fft))  # (N,2,n_fft,n_fft)
    power = f.abs().pow(2).sum(1)  # (N,n_fft,n_fft)
    freqs = torch.fft.fftfreq(n_fft, dtype=torch.float64)
    radius = torch.sqrt(freqs[:, None] ** 2 + freqs[None, :] ** 2)
    flat = power.reshape(n, -1)
    idx = flat.masked_fill((radius < 0.5 / patch_px).reshape(-1), 0.0).argmax(-1)
    fy, fx = freqs[idx // n_fft], freqs[idx % n_fft]
    sel = f.reshape(n, 2, -1)[torch.arange(n), :, idx]  # (N,2) complex at the peak
    dphi = torch.angle(sel[:, 1] * sel[:, 0].conj()).abs()
    return {
        "sf": torch.sqrt(fx**2 + fy**2),
        "orientation_deg": torch.rad2deg(torch.atan2(fy, fx)) % 180.0,
        "phase_deg": torch.rad2deg(dphi),
        "power_share": 2 * flat.gather(1, idx[:, None])[:, 0] / flat.sum(-1).clamp_min(1e-30),
    }


def orientation_kl(orientation_deg: Tensor, n_bins: int = 12) -> float:
    """KL(p‖uniform) in nats of the orientation histogram (n_bins over [0,180)); 0 = uniform, log(n_bins) max.

    A finite set quantises orientations, so even a uniform set of 256 scores about 0.02."""
    return kl_from_uniform((orientation_deg / (180.0 / n_bins)).long().clamp(0, n_bins - 1), n_bins)


def kl_from_uniform(bin_idx, n_bins: int) -> float:
    """KL(p‖uniform) in nats of the histogram of integer bin indices (a tensor or array, any shape) over ``n_bins``
    bins."""
    p = torch.bincount(torch.as_tensor(bin_idx).reshape(-1).long(), minlength=n_bins).to(torch.float64)
    p = p / p.sum()
    nz = p > 0
    return float((p[nz] * (p[nz] * n_bins).log()).sum())


def phase_fraction(phase_deg: Tensor, low: float = 60.0, high: float = 120.0) -> float:
    """Fraction of pairs whose phase difference lies in [low, high] degrees (quadrature ≈ 90°)."""
    return float(((phase_deg >= low) & (phase_deg <= high)).to(torch.float64).mean())


def scale_report(bases: Tensor, patch_px: int = 10) -> dict[str, float]:
    """Stage-1 acceptance numbers (docs/tuning.md §0, §10.1) for one scale's bases (N,D,K)."""
    pk = dft_peaks(bases, patch_px)
    sf = pk["sf"]
    share = trace_share(bases)
    return {
        "overlap": float(mean_overlap(bases)),
        "top2_share": share[2],
        "top10_share": share[10],
        "orientation_kl": orientation_kl(pk["orientation_deg"]),
        "phase_fraction": phase_fraction(pk["phase_deg"]),
        "sf_median": float(sf.median()),
        "sf_q10": float(torch.quantile(sf, 0.1)),
        "sf_q90": float(torch.quantile(sf, 0.9)),
        "sf_iqr": float(torch.quantile(sf, 0.75) - torch.quantile(sf, 0.25)),
        "peak_power_share": float(pk["power_share"].mean()),
    }


def stage1_report(bases: Tensor, patch_px: int = 10) -> dict[str, dict[str, float]]:
    """:func:`scale_report` per scale: bases (S,N,D,K) -> {"fine": {...}, "coarse": {...}} (S = 2) or
    {"scale0": ...} otherwise."""
    names = ["fine", "coarse"] if bases.shape[0] == 2 else [f"scale{i}" for i in range(bases.shape[0])]
    return {name: scale_report(bases[i], patch_px) for i, name in enumerate(names)}


def accepts(report: dict[str, float]) -> dict[str, bool]:
    """docs/tuning.md §0 stage-1 criteria on one :func:`scale_report`."""
    return {
        "overlap<=0.2": report["overlap"] <= 0.2,
        "top2<=0.4": report["top2_share"] <= 0.4,
        "orientation_kl<=0.2": report["orientation_kl"] <= 0.2,
        "phase>=0.7": report["phase_fraction"] >= 0.7,
        "sf_spread": report["sf_q90"] >= 1.5 * max(report["sf_q10"], 1e-9),
    }


def gabor_pair(
    orientation_deg: float, sf: float, patch_px: int = 10, sigma_px: float = 2.5, phase_deg: float = 0.0
) -> Tensor:
    """A unit-norm quadrature Gabor pair (D,2), D = patch_px² row-major; for tests and reference sets."""
    y, x = torch.meshgrid(torch.arange(patch_px, dtype=torch.float64), torch.arange(patch_px, dtype=torch.float64),
                          indexing="ij")
    c = (patch_px - 1) / 2.0
    th = math.radians(orientation_deg)
    u = (x - c) * math.cos(th) + (y - c) * math.sin(th)
    env = torch.exp(-((x - c) ** 2 + (y - c) ** 2) / (2 * sigma_px**2))
    ph = math.radians(phase_deg)
    b = torch.stack([env * torch.cos(2 * math.pi * sf * u + ph), env * torch.sin(2 * math.pi * sf * u + ph)], -1)
    b = b.reshape(patch_px * patch_px, 2)
    q, _ = torch.linalg.qr(b - b.mean(0))
    return q.to(torch.float32)


__all__ = [
    "accepts",
    "dft_peaks",
    "gabor_pair",
    "kl_from_uniform",
    "mean_overlap",
    "orientation_kl",
    "pair_overlaps",
    "phase_fraction",
    "scale_report",
    "stage1_report",
    "trace_share",
]
