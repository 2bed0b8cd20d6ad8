"""Diagnostics on inputs with known answers."""

from __future__ import annotations

import math

import pytest
import torch

from pursuit.encoder import diagnostics as dg
from pursuit.encoder import geometry


def _random_bases(n: int, d: int, seed: int = 0) -> torch.Tensor:
    return geometry.orthonormalise(torch.randn(n, d, 2, generator=torch.Generator().manual_seed(seed)))


@pytest.mark.parametrize("d", [20, 100])
def test_random_pairs_overlap_is_k_over_d(d):
    ov = dg.mean_overlap(_random_bases(256, d))
    assert ov == pytest.approx(2.0 / d, rel=0.1)


def test_overlap_identical_and_orthogonal():
    eye = torch.eye(6)
    b = torch.stack([eye[:, :2], eye[:, :2], eye[:, 2:4]])
    ov = dg.pair_overlaps(b)
    assert ov[0, 1] == pytest.approx(1.0) and ov[0, 2] == pytest.approx(0.0)


def test_trace_share_isotropic_and_collapsed():
    share = dg.trace_share(_random_bases(256, 100))
    assert share[2] < 0.06 and share[10] < 0.25  # isotropic ≈ 2/100, 10/100
    same = _random_bases(1, 100).expand(50, 100, 2)
    assert dg.trace_share(same)[2] == pytest.approx(1.0)


@pytest.mark.parametrize("orientation", [0.0, 30.0, 75.0, 120.0, 160.0])
@pytest.mark.parametrize("sf", [0.12, 0.2])
def test_gabor_orientation_sf_phase_recovered(orientation, sf):
    pk = dg.dft_peaks(dg.gabor_pair(orientation, sf)[None])
    err = abs((float(pk["orientation_deg"][0]) - orientation + 90.0) % 180.0 - 90.0)
    assert err < 8.0
    assert float(pk["sf"][0]) == pytest.approx(sf, abs=0.03)
    assert 60.0 <= float(pk["phase_deg"][0]) <= 120.0  # a quadrature pair


def test_gabor_set_scores_like_tuning_md():
    g = torch.Generator().manual_seed(2)
    o = torch.rand(256, generator=g) * 180
    f = 0.08 + 0.17 * torch.rand(256, generator=g)
    ph = torch.rand(256, generator=g) * 360
    gab = torch.stack([dg.gabor_pair(float(a), float(b), phase_deg=float(c)) for a, b, c in zip(o, f, ph)])
    rep = dg.scale_report(gab)
    assert rep["phase_fraction"] == 1.0 and rep["orientation_kl"] < 0.1
    assert 0.15 < rep["overlap"] < 0.3  # docs/tuning.md §10.1: hand-made Gabor sets 0.21–0.24
    ok = dg.accepts(rep)
    assert ok["top2<=0.4"] and ok["orientation_kl<=0.2"] and ok["phase>=0.7"] and ok["sf_spread"]
    rnd = dg.scale_report(_random_bases(256, 100))
    assert rnd["phase_fraction"] < 0.5 and not dg.accepts(rnd)["phase>=0.7"]


def test_orientation_kl():
    assert dg.orientation_kl(torch.arange(12) * 15.0 + 7.5) == pytest.approx(0.0, abs=1e-12)
    assert dg.orientation_kl(torch.full((50,), 10.0)) == pytest.approx(math.log(12))


def test_kl_from_uniform_by_hand():
    assert dg.kl_from_uniform(torch.tensor([0, 1, 2, 3]), 4) == pytest.approx(0.0, abs=1e-12)
    assert dg.kl_from_uniform(torch.tensor([0, 0, 1, 1]), 4) == pytest.approx(math.log(2))
    assert dg.kl_from_uniform(torch.tensor([0, 0, 0, 1]), 2) == pytest.approx(0.75 * math.log(1.5) + 0.25 * math.log(0.5))


def test_mean_overlap_is_the_mean_over_distinct_pairs_per_leading_index():
    bases = torch.linalg.qr(torch.randn(2, 16, 30, 2, generator=torch.Generator().manual_seed(3)))[0]
    per_scale = dg.mean_overlap(bases)
    assert per_scale.shape == (2,)
    for s in range(2):
        ov = dg.pair_overlaps(bases[s])
        iu = torch.triu_indices(16, 16, offset=1)
        assert per_scale[s].item() == pytest.approx(ov[iu[0], iu[1]].mean().item(), rel=1e-5)
