"""Experiments, Fig. 4C,D: fit a 2-D Gabor to each GASSOM basis vector, to plot prediction accuracy against the
spatial frequency of the basis vector.

The model, on a (size, size) patch with x the column index, y the row index and pixel centres at the integer
coordinates 0..size-1 (the convention of :mod:`pursuit.experiments.tuning`)::

    u =  (x − x0) cos θ + (y − y0) sin θ          (along the carrier's wave vector (cos θ, sin θ))
    v = −(x − x0) sin θ + (y − y0) cos θ
    g = A · exp(−u² / (2 σx²) − v² / (2 σy²)) · cos(2π f u + φ) + c

so σx is the envelope width across the stripes and σy along them. (θ, φ) and (θ + π, −φ) are the same Gabor, as
are (A, φ) and (−A, φ + π); amplitudes are kept ≥ 0 and orientations are reported modulo 180°.

The fit is :func:`scipy.optimize.least_squares` (trust-region reflective, box bounds, analytic Jacobian) from a
handful of starts: frequency and orientation at the peak of the zero-padded 2-D FFT magnitude, centre at the
energy centroid, and a few carrier phases. Each start gets a short run, and the one with the best r² is run on to
convergence (~20 ms per 10x10 patch, ~45 ms for a noise patch).
"""

from __future__ import annotations

from dataclasses import astuple, dataclass

import numpy as np
from scipy.optimize import least_squares

FREQ_BOUNDS_CYC_PER_PX = (0.02, 0.5)
N_PHASE_STARTS = 4  # carrier phases φ0 + kπ/2 tried per fit
SCREEN_NFEV = 12  # evaluations per phase start before the best start is polished
POLISH_NFEV = 100  # further evaluations for the best start
FFT_PAD = 64  # zero-padded FFT size: 1/64 cyc/px resolution for the initial frequency on a 10 px patch


@dataclass(frozen=True)
class GaborParams:
    """Parameters of :func:`gabor` (positions and widths in px, angles in rad, frequency in cycles/px)."""

    amplitude: float
    x0: float
    y0: float
    sigma_x: float
    sigma_y: float
    theta_rad: float
    freq_cyc_per_px: float
    phase_rad: float
    offset: float


@dataclass(frozen=True)
class GaborFit:
    """Result of :func:`fit_gabor`: ``params`` (θ wrapped to [0, π), φ to (−π, π]), ``r2`` the fraction of the
    patch's variance (about its mean) explained, and ``freq_cyc_per_px`` (= ``params.freq_cyc_per_px``)."""

    params: GaborParams
    r2: float
    freq_cyc_per_px: float


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """(size*size,) x (column) and y (row) coordinates of a row-major flattened patch."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    return x.ravel(), y.ravel()


def _model(p: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Gabor values (N,) at points x, y (N,) for the parameter vector p (9,) in :class:`GaborParams` order."""
    a, x0, y0, sx, sy, th, f, ph, c = p
    dx, dy = x - x0, y - y0
    cs, sn = np.cos(th), np.sin(th)
    u, v = dx * cs + dy * sn, -dx * sn + dy * cs
    return a * np.exp(-0.5 * ((u / sx) ** 2 + (v / sy) ** 2)) * np.cos(2 * np.pi * f * u + ph) + c


def _jacobian(p: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(N, 9) d model / d p. Analytic: a 2-point finite-difference Jacobian costs 9 extra evaluations per step,
    which is most of the time budget on a 100-pixel patch."""
    a, x0, y0, sx, sy, th, f, ph, _ = p
    dx, dy = x - x0, y - y0
    cs, sn = np.cos(th), np.sin(th)
    u, v = dx * cs + dy * sn, -dx * sn + dy * cs
    env = np.exp(-0.5 * ((u / sx) ** 2 + (v / sy) ** 2))
    arg = 2 * np.pi * f * u + ph
    ec, es = env * np.cos(arg), env * np.sin(arg)
    dg_du = a * (-ec * u / sx**2 - es * 2 * np.pi * f)
    dg_dv = a * (-ec * v / sy**2)
    jac = np.empty((x.size, 9))
    jac[:, 0] = ec
    jac[:, 1] = dg_du * -cs + dg_dv * sn  # du/dx0 = −cos θ, dv/dx0 = sin θ
    jac[:, 2] = dg_du * -sn + dg_dv * -cs  # du/dy0 = −sin θ, dv/dy0 = −cos θ
    jac[:, 3] = a * ec * u**2 / sx**3
    jac[:, 4] = a * ec * v**2 / sy**3
    jac[:, 5] = dg_du * v - dg_dv * u  # du/dθ = v, dv/dθ = −u
    jac[:, 6] = -a * es * 2 * np.pi * u
    jac[:, 7] = -a * es
    jac[:, 8] = 1.0
    return jac


def gabor(params: GaborParams | dict, size: int) -> np.ndarray:
    """The Gabor of ``params`` (a :class:`GaborParams` or a dict with its field names) on a (size, size) patch.

    Returns:
        (size, size) float64 array, row index y, column index x.
    """
    p = params if isinstance(params, GaborParams) else GaborParams(**params)
    x, y = _grid(size)
    return _model(np.array(astuple(p), dtype=np.float64), x, y).reshape(size, size)


def _fft_peak(z: np.ndarray) -> tuple[float, float]:
    """(frequency cyc/px, wave-vector angle rad) of the largest zero-padded FFT magnitude of a zero-mean patch
    z (size, size). Zero padding interpolates the spectrum, so a 10 px patch still gives a start within ~0.01
    cyc/px of the true frequency. The search is limited to the frequency bounds: below them the envelope's own
    low-pass spectrum would win for coarse Gabors, above 0.5 cyc/px lie only the FFT grid's corners."""
    mag = np.abs(np.fft.fft2(z, s=(FFT_PAD, FFT_PAD)))
    fy = np.fft.fftfreq(FFT_PAD)[:, None]
    fx = np.fft.fftfreq(FFT_PAD)[None, :]
    radius = np.hypot(fx, fy)
    in_bounds = (radius >= FREQ_BOUNDS_CYC_PER_PX[0]) & (radius <= FREQ_BOUNDS_CYC_PER_PX[1])
    mag = np.where(in_bounds, mag, 0.0)
    iy, ix = np.unravel_index(np.argmax(mag), mag.shape)
    return float(radius[iy, ix]), float(np.arctan2(fy[iy, 0], fx[0, ix]))


def _wrap_params(p: np.ndarray) -> GaborParams:
    """Canonical form of a fitted vector: θ in [0, π) (flipping θ by π flips the phase's sign), φ in (−π, π]."""
    a, x0, y0, sx, sy, th, f, ph, c = (float(v) for v in p)
    k = np.floor(th / np.pi)
    th -= k * np.pi
    if int(k) % 2:
        ph = -ph
    ph = float(np.pi - np.mod(np.pi - ph, 2 * np.pi))
    return GaborParams(a, x0, y0, sx, sy, float(th), f, ph, c)


FEASIBLE_EPS = 1e-6  # least_squares' trf method needs a start strictly inside the bounds


def _start(z: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The fit's start and bounds for a standardised (size, size) patch ``z``: (start, lower, upper, linear
    amplitude, linear phase); parameters as :func:`_model` takes them."""
    size = z.shape[0]
    # Start: FFT peak for (f, θ); energy centroid for (x0, y0); one envelope width from the energy's radial second
    # moment (the squared envelope has variance σ²/2 per axis, so σ² in all), clipped to the bounds.
    f0, th0 = _fft_peak(z)
    w = z.ravel() ** 2 / z.size  # sums to 1: z has unit variance
    cx, cy = w @ x, w @ y
    spread = np.sqrt(w @ ((x - cx) ** 2 + (y - cy) ** 2))
    margin = size / 4.0
    lo = np.array([0.0, -margin, -margin, 0.5, 0.5, -3 * np.pi, FREQ_BOUNDS_CYC_PER_PX[0], -3 * np.pi, -np.inf])
    hi = np.array([np.inf, size - 1 + margin, size - 1 + margin, size, size, 3 * np.pi, FREQ_BOUNDS_CYC_PER_PX[1],
                   3 * np.pi, np.inf])
    start = np.clip(np.array([1.0, cx, cy, spread, spread, th0, f0, 0.0, 0.0]), lo + FEASIBLE_EPS, hi - FEASIBLE_EPS)

    # The phase start: the best carrier phase and amplitude for the start's envelope, found linearly from the
    # projections on the cos and sin carriers. The other starts step it by π/2: the start's envelope and frequency
    # are only approximate, and its linear phase can lie in a wrong basin (e.g. fitting one lobe of an odd Gabor).
    env_cos = _model(np.r_[1.0, start[1:7], 0.0, 0.0], x, y)
    env_sin = _model(np.r_[1.0, start[1:7], -np.pi / 2, 0.0], x, y)
    (ca, sa), *_ = np.linalg.lstsq(np.stack([env_cos, env_sin], axis=1), z.ravel(), rcond=None)
    # ca·cos(α) + sa·sin(α) = A·cos(α − atan2(sa, ca)); the floor keeps the start off the A = 0 bound.
    ph_lin, amp_lin = -np.arctan2(sa, ca), max(float(np.hypot(ca, sa)), 0.1)
    return start, lo, hi, amp_lin, ph_lin


def fit_gabor(patch: np.ndarray) -> GaborFit:
    """Least-squares Gabor fit of one square patch.

    Args:
        patch: (size, size) array (any units; the fitted amplitude and offset come back in the same units).

    Returns:
        :class:`GaborFit`. Frequency bounds [0.02, 0.5] cyc/px, envelope widths [0.5, size] px, centre within a
        quarter patch of the patch. A constant patch has nothing to fit: r2 = 0, amplitude 0, frequency NaN.

    When the envelope holds little of a cycle (f·σx ≲ 0.25) an odd-phase Gabor is close to a derivative of a
    Gaussian, whose frequency trades off against its amplitude: the fit is then good (high r2) but its frequency
    is poorly determined.
    """
    patch = np.asarray(patch, dtype=np.float64)
    if patch.ndim != 2 or patch.shape[0] != patch.shape[1]:
        raise ValueError(f"patch must be a square 2-D array, got shape {patch.shape}")
    if not np.all(np.isfinite(patch)):
        raise ValueError("patch contains non-finite values")
    size = patch.shape[0]
    mean, sd = float(patch.mean()), float(patch.std())
    if sd == 0:
        c = (size - 1) / 2.0
        return GaborFit(GaborParams(0.0, c, c, float(size), float(size), 0.0, np.nan, 0.0, mean), 0.0, np.nan)
    x, y = _grid(size)
    # Fit the standardised patch: the solver's tolerances are then independent of the basis vectors' scale.
    z = (patch - mean) / sd

    best_p, best_cost = _multistart_fit(z, x, y)
    r2 = float(1.0 - 2.0 * best_cost / float(z.size))  # z has unit variance, so SS_tot = N; cost = SS_res / 2

    # Back to the patch's units: only the amplitude and offset depend on the standardisation.
    best_p = best_p.copy()
    best_p[0] *= sd
    best_p[8] = best_p[8] * sd + mean
    params = _wrap_params(best_p)
    return GaborFit(params, r2, params.freq_cyc_per_px)


def _multistart_fit(z: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """Bounded least squares of the Gabor model on the standardised patch ``z`` from every phase start: the best
    parameters (9,) and their cost (half the sum of squared residuals)."""
    start, lo, hi, amp_lin, ph_lin = _start(z, x, y)

    def residual(p: np.ndarray) -> np.ndarray:
        return _model(p, x, y) - z.ravel()

    def jac(p: np.ndarray) -> np.ndarray:
        return _jacobian(p, x, y)

    def solve(p0: np.ndarray, max_nfev: int):
        # x_scale="jac": the parameters have very different natural scales (px vs cyc/px vs rad).
        return least_squares(residual, p0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
                             ftol=1e-8, xtol=1e-8, gtol=1e-8, max_nfev=max_nfev)

    # Screen every phase start with a short run, then polish only the best: a Gabor-like patch converges from
    # its good starts in ~10 evaluations, while a start in the wrong basin (or a noise patch) can wander for
    # hundreds, which would blow the time budget if every start ran to convergence.
    screened = []
    for k in range(N_PHASE_STARTS):
        p0 = start.copy()
        p0[0] = amp_lin
        p0[7] = ph_lin + k * np.pi / 2
        screened.append(solve(np.clip(p0, lo + FEASIBLE_EPS, hi - FEASIBLE_EPS), SCREEN_NFEV))
    best = min(screened, key=lambda sol: sol.cost)
    if best.status == 0:  # stopped by max_nfev, not converged
        polished = solve(best.x, POLISH_NFEV)
        best = polished if polished.cost <= best.cost else best
    return best.x, float(best.cost)


def fit_bases(bases: np.ndarray) -> dict[str, np.ndarray]:
    """Gabor fits of M basis vectors.

    Args:
        bases: (M, D) array, D = size², each row a row-major flattened (size, size) patch.

    Returns:
        dict of (M,) float64 arrays: ``freq_cyc_per_px``, ``orientation_deg`` (the carrier's wave vector, in
        [0, 180)) and ``r2`` (fraction of each basis vector's variance explained; read the frequency of a
        poorly fitted vector, e.g. r2 < 0.5, as undefined).
    """
    bases = np.asarray(bases, dtype=np.float64)
    if bases.ndim != 2:
        raise ValueError(f"bases must be a 2-D (M, D) array, got shape {bases.shape}")
    size = int(round(np.sqrt(bases.shape[1])))
    if size * size != bases.shape[1]:
        raise ValueError(f"basis dimension D = {bases.shape[1]} is not a square number of pixels")
    out = {k: np.empty(bases.shape[0]) for k in ("freq_cyc_per_px", "orientation_deg", "r2")}
    # One least-squares problem per vector: scipy's solver is not batched, and M <= ~1000 keeps this to a minute.
    for i, row in enumerate(bases):
        fit = fit_gabor(row.reshape(size, size))
        out["freq_cyc_per_px"][i] = fit.freq_cyc_per_px
        out["orientation_deg"][i] = np.degrees(fit.params.theta_rad) % 180.0
        out["r2"][i] = fit.r2
    return out


__all__ = ["GaborFit", "GaborParams", "fit_bases", "fit_gabor", "gabor"]
