"""Experiments, Fig. 12 ablation statistics: paired comparisons of per-run scores (with effect sizes) and the
sinusoid fits used to compare the amplitude and phase of periodic traces between conditions.

* :func:`paired_comparison`: two-sided paired t-test and Cohen's d / d_z of ``other`` against ``reference``.
* :func:`sine_fit`: closed-form least-squares A·sin(2π f t + φ) + c, batched over leading dimensions.
* :func:`phase_difference_deg`: a phase difference wrapped to (−180°, 180°].
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from scipy import stats as sps


def _finite_1d(name: str, values) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one score per pair), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(f"{name} has non-finite values at indices {bad.tolist()}")
    return arr


def _ratio(num: float, den: float) -> float:
    """num / den for den ≥ 0, without warnings: ±inf for den = 0 and num ≠ 0, NaN for 0 / 0."""
    if den > 0:
        return num / den
    return float(np.copysign(np.inf, num)) if num != 0 else float("nan")


def paired_comparison(reference, other) -> dict[str, float | int]:
    """Two-sided paired t-test of ``other`` against ``reference`` (pairs matched by index, e.g. by seed).

    Args:
        reference, other: (n,) scores, n ≥ 2, finite; any units (the same for both).

    Returns:
        dict: ``n``; ``mean_reference``, ``mean_other``, ``mean_difference`` (other − reference), in the scores'
        units; ``t`` (n − 1 degrees of freedom, the sign of the mean difference) and ``p`` (two-sided);
        ``cohens_d`` = mean_difference / sqrt((sd_ref² + sd_other²) / 2) and ``cohens_dz`` = mean_difference /
        sd(other − reference), both with ddof = 1. Differences of zero variance give t = ±inf, p = 0 (or t = NaN,
        p = 1 when every difference is 0), and likewise ±inf / NaN effect sizes, without warnings.

    Raises:
        ValueError: unequal lengths, n < 2, not 1-D, or non-finite values.
    """
    ref = _finite_1d("reference", reference)
    oth = _finite_1d("other", other)
    if ref.size != oth.size:
        raise ValueError(f"reference and other must have the same length (paired samples), got {ref.size} and "
                         f"{oth.size}")
    n = int(ref.size)
    if n < 2:
        raise ValueError(f"a paired comparison needs at least 2 pairs, got {n}")

    diff = oth - ref
    mean_diff = float(diff.mean())
    sd_diff = float(diff.std(ddof=1))
    if sd_diff > 0:
        res = sps.ttest_rel(oth, ref)
        t, p = float(res.statistic), float(res.pvalue)
    else:  # scipy warns and gives NaN here; all-equal differences are certain (p = 0) unless all are 0 (p = 1)
        t = _ratio(mean_diff, 0.0)
        p = 1.0 if np.isnan(t) else 0.0
    pooled_sd = float(np.sqrt((ref.var(ddof=1) + oth.var(ddof=1)) / 2.0))
    return {
        "n": n,
        "mean_reference": float(ref.mean()),
        "mean_other": float(oth.mean()),
        "mean_difference": mean_diff,
        "t": t,
        "p": p,
        "cohens_d": _ratio(float(oth.mean() - ref.mean()), pooled_sd),
        "cohens_dz": _ratio(mean_diff, sd_diff),
    }


def sine_fit(signal, freq_cycles_per_sample: float) -> dict[str, np.ndarray]:
    """Least-squares fit signal[..., t] ≈ A·sin(2π f t + φ) + c at a known frequency f, t = 0..T−1.

    The model is linear in (a, b, c) with a = A cos φ, b = A sin φ on the regressors [sin 2πft, cos 2πft, 1], so
    one pseudo-inverse of the (T, 3) design matrix fits every trace at once.

    Args:
        signal: (..., T) array, T ≥ 3 samples along the last axis; any units.
        freq_cycles_per_sample: f, in cycles per sample; must not make the regressors collinear over T samples
            (e.g. f = 0 or f = 0.5, where sin 2πft vanishes at integer t).

    Returns:
        dict of (...) float64 arrays: ``amplitude`` A ≥ 0 and ``offset`` c in the signal's units, ``phase_rad`` φ in
        (−π, π] (0 when A = 0). Non-finite samples give NaN for that trace only.
    """
    y = np.asarray(signal, dtype=np.float64)
    if y.ndim < 1 or y.shape[-1] < 3:
        raise ValueError(f"signal needs at least 3 samples along its last axis, got shape {y.shape}")
    f = float(freq_cycles_per_sample)
    if not np.isfinite(f):
        raise ValueError(f"freq_cycles_per_sample must be finite, got {freq_cycles_per_sample}")
    t = np.arange(y.shape[-1], dtype=np.float64)
    design = np.stack([np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t), np.ones_like(t)], axis=1)  # (T, 3)
    if np.linalg.matrix_rank(design) < 3:
        raise ValueError(f"freq_cycles_per_sample = {f} makes sin, cos and the constant collinear over "
                         f"{t.size} samples (an integer or half-integer frequency): amplitude and phase are undefined")
    coef = y @ np.linalg.pinv(design).T  # (..., 3): the normal equations' solution for every trace
    a, b, c = coef[..., 0], coef[..., 1], coef[..., 2]
    phase = np.arctan2(b, a)
    phase = np.where(phase <= -np.pi, np.pi, phase)  # arctan2 can return −π exactly (b = −0.0, a < 0)
    return {"amplitude": np.hypot(a, b), "phase_rad": phase, "offset": c}


def phase_difference_deg(phase_a, phase_b, *, unit: Literal["deg", "rad"] = "deg"):
    """Phase difference a − b in degrees, wrapped to (−180°, 180°].

    Args:
        phase_a, phase_b: broadcastable arrays (or scalars) of phases, in degrees by default, or in radians
            (as :func:`sine_fit` returns them) with ``unit="rad"``.

    Returns:
        The wrapped difference in degrees, broadcast shape (a float for scalar inputs).
    """
    if unit not in ("deg", "rad"):
        raise ValueError(f"unit must be 'deg' or 'rad', got {unit!r}")
    d = np.subtract(phase_a, phase_b, dtype=np.float64)
    if unit == "rad":
        d = np.degrees(d)
    wrapped = 180.0 - np.mod(180.0 - d, 360.0)
    # np.mod of a tiny negative number can round up to exactly 360, giving −180: move it to the closed end
    wrapped = np.where(wrapped <= -180.0, wrapped + 360.0, wrapped)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


__all__ = ["paired_comparison", "phase_difference_deg", "sine_fit"]
