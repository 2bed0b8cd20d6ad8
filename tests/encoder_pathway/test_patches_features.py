"""Patches (ALGORITHMS §2), pyramid reduce (§1), phi_v (Eq. 5-6), reward (Eq. 11-12) and the guarded z-score."""

import numpy as np
import torch

from pursuit.encoder import features as feat
from pursuit.encoder.patches import extract_patches
from pursuit.senses.fovea import pyramid_reduce


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_patches_zero_mean_unit_norm_and_order():
    w = torch.rand(2, 2, 55, 55, generator=_gen())
    x = extract_patches(w)
    assert x.shape == (2, 2, 100, 100) and x.dtype == torch.float32
    assert torch.allclose(x.mean(-1), torch.zeros(2, 2, 100), atol=1e-6)
    assert torch.allclose(x.norm(dim=-1), torch.ones(2, 2, 100), atol=1e-5)
    raw = w[1, 0, 5 * 3 : 5 * 3 + 10, 5 * 7 : 5 * 7 + 10].reshape(-1)  # patch i = 10a + b, row-major pixels
    raw = raw - raw.mean()
    assert torch.allclose(x[1, 0, 37], raw / raw.norm(), atol=1e-5)


def test_blank_patches_stay_near_zero():
    w = torch.full((1, 2, 55, 55), 0.7)
    assert extract_patches(w).norm(dim=-1).max() < 1e-2


def test_pyramid_reduce_shape_and_constant():
    img = np.full((3, 110, 110), 0.25, np.float32)
    out = pyramid_reduce(img)
    assert out.shape == (3, 55, 55) and out.dtype == np.float32
    assert np.allclose(out, 0.25, atol=1e-6)
    stripes = np.tile(np.array([0.0, 1.0], np.float32), 55)[None].repeat(110, 0)  # Nyquist: must be blurred away
    assert np.ptp(pyramid_reduce(stripes)[:, 2:-2]) < 1e-6


def test_reward_zero_static_negative_moving():
    p = torch.randn(2, 2, 100, 16, 2, generator=_gen(1))
    assert torch.equal(feat.reward(p, p), torch.zeros(2))
    moved = p + 0.1 * torch.randn(p.shape, generator=_gen(2))
    r = feat.reward(moved, p)
    assert (r < 0).all()


def test_phi_v_shape_and_nonnegative():
    e = torch.rand(3, 2, 100, 256, generator=_gen(3))
    phi = feat.visual_features(e)
    assert phi.shape == (3, 512) and (phi >= 0).all()
    assert torch.allclose(phi[1, 256 + 5], e[1, 1, :, 5].mean())


def test_proprio_norm_guards():
    cfg = feat.NormConfig(warmup=5, clip=3.0)
    st = feat.init_norm(16)
    g = _gen(4)
    for i in range(10):
        raw = 2.0 + 0.5 * torch.randn(4, 16, generator=g)
        phi, u, st = feat.proprio_features(cfg, st, raw)
        if i == 0:
            assert torch.equal(phi, torch.zeros_like(phi))  # warm-up: statistics not trusted yet
    assert u.shape == (4, 12) and phi.abs().max() <= 3.0
    assert torch.allclose(st.mean, torch.full((16,), 2.0), atol=0.25)
    assert torch.allclose(st.var.sqrt(), torch.full((16,), 0.5), atol=0.2)
