"""Fig. 4C,D Gabor fits: the model's conventions, recovery of planted Gabors, and rejection of noise."""

from __future__ import annotations

import numpy as np
import pytest

from pursuit.experiments import gabor as gb

SIZE = 10
ORIENTATIONS_DEG = (0.0, 45.0, 100.0, 160.0)
PHASES_RAD = (0.0, np.pi / 2, -2.3)


def _orientation_error_deg(a_deg: float, b_deg: float) -> float:
    """|a − b| modulo 180° (a Gabor's wave vector θ and θ + 180° are the same orientation)."""
    d = (a_deg - b_deg) % 180.0
    return min(d, 180.0 - d)


def _planted(freq: float, theta_deg: float, phase: float, rng: np.random.Generator, amplitude: float = 1.0):
    """A planted Gabor and its noisy patch (noise sd 0.02 of the amplitude). The envelope across the stripes
    holds at least half a cycle (σx ≥ 0.5/f): with less, an odd Gabor's frequency is not identifiable (see
    fit_gabor's docstring), whatever the fitter."""
    p = gb.GaborParams(amplitude=amplitude, x0=4.5 + rng.uniform(-1, 1), y0=4.5 + rng.uniform(-1, 1),
                       sigma_x=max(2.0, 0.5 / freq), sigma_y=3.0, theta_rad=np.radians(theta_deg),
                       freq_cyc_per_px=freq, phase_rad=phase, offset=amplitude * rng.uniform(-0.2, 0.2))
    return p, gb.gabor(p, SIZE) + rng.normal(0.0, 0.02 * amplitude, (SIZE, SIZE))


# ------------------------------------------------------------------------------------------- the model
def test_gabor_conventions():
    p = dict(amplitude=2.0, x0=3.0, y0=6.0, sigma_x=2.0, sigma_y=1e6, theta_rad=0.0, freq_cyc_per_px=0.25,
             phase_rad=0.0, offset=0.5)
    g = gb.gabor(p, SIZE)  # a dict works as well as GaborParams
    assert g.shape == (SIZE, SIZE)
    # θ = 0: the wave vector points along x = columns, so with an endless σy every row is the same...
    np.testing.assert_allclose(g, np.broadcast_to(g[0], g.shape), atol=1e-9)
    # ...and the cosine carrier peaks at the centre column x0 = 3 (pixel centres at integer coordinates)
    assert g[0, 3] == pytest.approx(2.5)
    assert np.argmax(g[0]) == 3
    # θ = 90°: the pattern turns onto the rows, centred on y0
    g90 = gb.gabor(gb.GaborParams(**{**p, "theta_rad": np.pi / 2, "x0": 6.0, "y0": 3.0}), SIZE)
    np.testing.assert_allclose(g90, g.T, atol=1e-9)


# ------------------------------------------------------------------------------------------- recovery
@pytest.mark.parametrize("freq", [0.08, 0.12, 0.2, 0.3])
def test_planted_gabors_are_recovered(freq):
    rng = np.random.default_rng(int(freq * 1000))
    for theta_deg in ORIENTATIONS_DEG:
        for phase in PHASES_RAD:
            _, patch = _planted(freq, theta_deg, phase, rng)
            fit = gb.fit_gabor(patch)
            label = f"f={freq} θ={theta_deg}° φ={phase:.2f}: fitted f={fit.freq_cyc_per_px:.4f} " \
                    f"θ={np.degrees(fit.params.theta_rad):.1f}° r2={fit.r2:.3f}"
            assert fit.freq_cyc_per_px == pytest.approx(freq, rel=0.10), label
            assert _orientation_error_deg(np.degrees(fit.params.theta_rad), theta_deg) < 10.0, label
            assert fit.r2 > 0.9, label
            assert fit.freq_cyc_per_px == fit.params.freq_cyc_per_px


def test_fit_is_in_the_patch_units_and_canonical():
    # basis vectors are unit-norm (~0.1 per pixel): amplitude and offset must come back in those units
    rng = np.random.default_rng(7)
    planted, patch = _planted(0.2, 130.0, 1.0, rng, amplitude=0.05)
    fit = gb.fit_gabor(patch)
    assert fit.params.amplitude == pytest.approx(0.05, rel=0.05)
    assert fit.params.offset == pytest.approx(planted.offset, abs=0.05 * 0.05)
    assert fit.params.amplitude >= 0.0
    assert 0.0 <= fit.params.theta_rad < np.pi
    assert -np.pi < fit.params.phase_rad <= np.pi
    # the canonical parameters reproduce the fit
    ss_res = np.sum((gb.gabor(fit.params, SIZE) - patch) ** 2)
    assert 1.0 - ss_res / np.sum((patch - patch.mean()) ** 2) == pytest.approx(fit.r2, abs=1e-9)


def test_pure_noise_fits_badly():
    rng = np.random.default_rng(3)
    r2 = [gb.fit_gabor(rng.normal(size=(SIZE, SIZE))).r2 for _ in range(6)]
    assert max(r2) < 0.5, r2


def test_constant_patch_has_no_frequency():
    fit = gb.fit_gabor(np.full((SIZE, SIZE), 0.3))
    assert fit.r2 == 0.0 and np.isnan(fit.freq_cyc_per_px) and fit.params.offset == pytest.approx(0.3)


@pytest.mark.parametrize("bad", [np.zeros((4, 5)), np.zeros(16), np.full((3, 3), np.nan)])
def test_fit_gabor_rejects_bad_patches(bad):
    with pytest.raises(ValueError, match="square|non-finite"):
        gb.fit_gabor(bad)


# ------------------------------------------------------------------------------------------- bases
def test_fit_bases_reads_row_major_patches():
    rng = np.random.default_rng(11)
    # θ = 0 and θ = 90° differ only by a transpose: a column-major reshape would swap the two orientations
    planted = [(0.12, 0.0), (0.3, 90.0), (0.2, 45.0)]
    rows = [_planted(f, th, 0.7, rng, amplitude=0.1)[1].ravel() for f, th in planted]
    rows.append(rng.normal(size=SIZE * SIZE))
    out = gb.fit_bases(np.stack(rows))
    assert set(out) == {"freq_cyc_per_px", "orientation_deg", "r2"}
    assert all(v.shape == (4,) for v in out.values())
    for i, (f, th) in enumerate(planted):
        assert out["freq_cyc_per_px"][i] == pytest.approx(f, rel=0.10)
        assert _orientation_error_deg(out["orientation_deg"][i], th) < 10.0
        assert out["r2"][i] > 0.9
    assert out["r2"][3] < 0.5
    assert np.all((out["orientation_deg"] >= 0.0) & (out["orientation_deg"] < 180.0))
    with pytest.raises(ValueError, match="square"):
        gb.fit_bases(np.zeros((2, 99)))


def test_fit_keeps_its_evaluation_budget(monkeypatch):
    """What keeps a fit fast (its time is measured by ``pursuit bench``, not here): every phase start is screened
    with a short budget and only the best one is polished, never every start run to convergence, and the solver
    gets the analytic Jacobian."""
    solves = []
    real = gb.least_squares

    def spy(fun, x0, jac=None, max_nfev=None, **kw):
        solves.append((max_nfev, jac))
        return real(fun, x0, jac=jac, max_nfev=max_nfev, **kw)

    monkeypatch.setattr(gb, "least_squares", spy)
    rng = np.random.default_rng(5)
    patches = [_planted(f, th, 0.4, rng)[1] for f in (0.1, 0.25) for th in (20.0, 80.0, 140.0)]
    patches += [rng.normal(size=(SIZE, SIZE)) for _ in range(4)]
    for p in patches:
        solves.clear()
        gb.fit_gabor(p)
        budgets = [n for n, _ in solves]
        assert budgets[:gb.N_PHASE_STARTS] == [gb.SCREEN_NFEV] * gb.N_PHASE_STARTS
        assert budgets[gb.N_PHASE_STARTS:] in ([], [gb.POLISH_NFEV])
        assert all(callable(jac) for _, jac in solves)
