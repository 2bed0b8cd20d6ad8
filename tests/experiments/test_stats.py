"""Fig. 12 ablation statistics: the paired t-test against scipy, effect sizes, input checks, sine fits, wrapping."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy import stats as sps

from pursuit.experiments import stats as st


# ------------------------------------------------------------------------------------------- paired comparison
@pytest.mark.parametrize("seed, n", [(0, 2), (1, 2), (2, 3), (3, 5), (4, 10), (5, 40), (6, 200)])
def test_paired_t_and_p_match_scipy(seed, n):
    rng = np.random.default_rng(seed)
    ref = rng.normal(1.0, 0.5, n)
    other = ref + rng.normal(0.2 * (seed % 3 - 1), 0.3, n)  # negative, zero and positive true effects
    out = st.paired_comparison(ref, other)
    expected = sps.ttest_rel(other, ref)  # other − reference, as paired_comparison signs it
    assert out["n"] == n
    assert out["t"] == pytest.approx(expected.statistic, rel=1e-10, abs=1e-10)
    assert out["p"] == pytest.approx(expected.pvalue, rel=1e-10, abs=1e-10)
    assert out["mean_difference"] == pytest.approx(other.mean() - ref.mean(), abs=1e-12)
    assert out["mean_reference"] == pytest.approx(ref.mean()) and out["mean_other"] == pytest.approx(other.mean())


def test_effect_sizes_match_their_formulas():
    rng = np.random.default_rng(42)
    ref, other = rng.normal(0.0, 1.0, 12), rng.normal(0.7, 2.0, 12)
    out = st.paired_comparison(ref, other)
    sd_ref, sd_other = np.std(ref, ddof=1), np.std(other, ddof=1)
    d = (np.mean(other) - np.mean(ref)) / np.sqrt((sd_ref**2 + sd_other**2) / 2)
    diff = other - ref
    assert out["cohens_d"] == pytest.approx(d, rel=1e-12)
    assert out["cohens_dz"] == pytest.approx(diff.mean() / diff.std(ddof=1), rel=1e-12)
    # d_z and t differ by exactly sqrt(n)
    assert out["t"] == pytest.approx(out["cohens_dz"] * np.sqrt(12), rel=1e-12)
    # lists work as well as arrays, and the sign follows other − reference
    assert st.paired_comparison(list(other), list(ref))["cohens_d"] == pytest.approx(-d, rel=1e-12)


def test_zero_variance_differences_without_warnings():
    ref = np.array([1.0, 2.0, 4.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any RuntimeWarning (division by zero, invalid value) fails the test
        shifted = st.paired_comparison(ref, ref + 0.5)  # 0.5 is exact in binary: the differences are all equal
        same = st.paired_comparison(ref, ref)
        down = st.paired_comparison(ref, ref - 0.5)
        constant = st.paired_comparison([1.0, 1.0], [2.0, 2.0])
    assert shifted["t"] == np.inf and shifted["p"] == 0.0 and shifted["cohens_dz"] == np.inf
    assert down["t"] == -np.inf and down["p"] == 0.0
    assert np.isnan(same["t"]) and same["p"] == 1.0 and same["mean_difference"] == 0.0
    assert np.isnan(same["cohens_dz"]) and same["cohens_d"] == 0.0
    assert constant["cohens_d"] == np.inf  # both samples constant: no spread to scale by


@pytest.mark.parametrize("ref, other, message", [
    ([1.0, 2.0, 3.0], [1.0, 2.0], r"same length.*3 and 2"),
    ([1.0], [2.0], r"at least 2 pairs, got 1"),
    ([], [], r"at least 2 pairs, got 0"),
    ([1.0, np.nan, 3.0], [1.0, 2.0, 3.0], r"reference has non-finite values at indices \[1\]"),
    ([1.0, 2.0, 3.0], [1.0, 2.0, np.inf], r"other has non-finite values at indices \[2\]"),
    ([[1.0, 2.0]], [[1.0, 2.0]], r"reference must be 1-D"),
])
def test_paired_comparison_rejects_bad_input(ref, other, message):
    with pytest.raises(ValueError, match=message):
        st.paired_comparison(ref, other)


# ------------------------------------------------------------------------------------------- sine fit
def _sines(amplitude, phase, offset, freq, n_samples):
    t = np.arange(n_samples)
    return amplitude[..., None] * np.sin(2 * np.pi * freq * t + phase[..., None]) + offset[..., None]


def test_sine_fit_is_exact_on_noiseless_batches():
    rng = np.random.default_rng(0)
    amp = rng.uniform(0.5, 3.0, (3, 2))
    phase = rng.uniform(-np.pi, np.pi, (3, 2))
    phase[0, 0] = np.pi  # the closed end of (−π, π]
    offset = rng.uniform(-1.0, 1.0, (3, 2))
    freq = 0.037  # not a whole number of cycles over T: the fit must not rely on orthogonal regressors
    fit = st.sine_fit(_sines(amp, phase, offset, freq, 101), freq)
    assert all(v.shape == (3, 2) for v in fit.values())
    np.testing.assert_allclose(fit["amplitude"], amp, rtol=1e-10)
    np.testing.assert_allclose(fit["offset"], offset, atol=1e-10)
    np.testing.assert_allclose(st.phase_difference_deg(fit["phase_rad"], phase, unit="rad"), 0.0, atol=1e-8)
    assert np.all((fit["phase_rad"] > -np.pi) & (fit["phase_rad"] <= np.pi))
    assert fit["phase_rad"][0, 0] == pytest.approx(np.pi, abs=1e-10)


def test_sine_fit_with_noise_and_negative_amplitude():
    rng = np.random.default_rng(1)
    freq, n = 0.05, 400
    amp, phase, offset = np.array([2.0]), np.array([-2.0]), np.array([0.3])
    noisy = _sines(amp, phase, offset, freq, n) + rng.normal(0.0, 0.3, (1, n))
    fit = st.sine_fit(noisy[0], freq)  # 1-D input gives 0-d outputs
    assert fit["amplitude"].shape == ()
    # standard errors ~ sd·sqrt(2/n) = 0.02 for A and c, 0.01 rad for φ: 5 SE margins
    assert fit["amplitude"] == pytest.approx(2.0, abs=0.1)
    assert fit["offset"] == pytest.approx(0.3, abs=0.1)
    assert abs(st.phase_difference_deg(fit["phase_rad"], -2.0, unit="rad")) < np.degrees(0.05)
    # −A·sin(x + φ) = A·sin(x + φ + π): amplitude stays ≥ 0 and the phase moves by 180°
    flipped = st.sine_fit(2 * offset[0] - noisy[0], freq)
    assert flipped["amplitude"] == pytest.approx(fit["amplitude"], rel=1e-12)
    assert abs(st.phase_difference_deg(flipped["phase_rad"], fit["phase_rad"], unit="rad")) == pytest.approx(180.0, abs=1e-8)


def test_sine_fit_nan_trace_stays_local_and_bad_frequencies_raise():
    sig = _sines(np.ones(2), np.zeros(2), np.zeros(2), 0.1, 50)
    sig[1, 7] = np.nan
    fit = st.sine_fit(sig, 0.1)
    assert fit["amplitude"][0] == pytest.approx(1.0) and np.isnan(fit["amplitude"][1])
    for bad in (0.0, 0.5, 1.0):
        with pytest.raises(ValueError, match="collinear"):
            st.sine_fit(sig, bad)
    with pytest.raises(ValueError, match="at least 3 samples"):
        st.sine_fit(np.zeros((4, 2)), 0.1)


# ------------------------------------------------------------------------------------------- phase difference
def test_phase_difference_wraps_to_half_open_interval():
    a = np.array([190.0, -190.0, 180.0, -180.0, 540.0, 0.0, 359.0, -1e-20])
    b = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 720.0, 0.0, 180.0])
    np.testing.assert_allclose(st.phase_difference_deg(a, b),  # degrees by default
                               [-170.0, 170.0, 180.0, 180.0, 180.0, 0.0, -1.0, 180.0], atol=1e-12)
    assert st.phase_difference_deg(np.pi / 2, -np.pi / 2 + 0.1, unit="rad") == pytest.approx(180.0 - np.degrees(0.1))
    assert st.phase_difference_deg(np.pi, -np.pi, unit="rad") == pytest.approx(0.0, abs=1e-12)
    assert st.phase_difference_deg(np.degrees(2.0), np.degrees(-2.0)) == pytest.approx(
        st.phase_difference_deg(2.0, -2.0, unit="rad"), abs=1e-12)
    assert isinstance(st.phase_difference_deg(10.0, 20.0), float)
    rng = np.random.default_rng(2)
    d = st.phase_difference_deg(rng.uniform(-20, 20, 1000), rng.uniform(-20, 20, 1000))
    assert np.all((d > -180.0) & (d <= 180.0))
    with pytest.raises(ValueError, match="unit"):
        st.phase_difference_deg(0.0, 0.0, unit="grad")  # type: ignore[arg-type]
