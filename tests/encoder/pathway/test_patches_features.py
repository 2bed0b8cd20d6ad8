"""Patches (docs/model.md §2), pyramid reduce (docs/model.md §1), phi_v (Eq. 5-6), reward (Eq. 11-12) and the guarded z-score."""

from dataclasses import replace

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


def test_the_strided_cut_is_unfold_bit_for_bit():
    """The one-copy strided cut gives exactly ``F.unfold``'s patches, for a batch and for a non-contiguous input."""
    import torch.nn.functional as F

    from pursuit.encoder.patches import cut_patches

    w = torch.rand(3, 2, 55, 55, generator=_gen(7))
    for windows in (w, w.transpose(-1, -2)):
        cols = F.unfold(windows.reshape(6, 1, 55, 55), kernel_size=10, stride=5)
        assert torch.equal(cut_patches(windows), cols.transpose(1, 2).reshape(3, 2, 100, 100))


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


def test_the_reward_is_its_component_form_bit_for_bit():
    """Squaring the difference in place and summing the pair's halves rounds as the strided component form."""
    g = _gen(6)
    for shape in ((1, 2, 100, 256, 2), (3, 2, 7, 5, 2)):
        p, p_prev = torch.randn(*shape, generator=g), torch.randn(*shape, generator=g)
        d0, d1 = (p - p_prev)[..., 0], (p - p_prev)[..., 1]
        first = -0.5 * (d0 * d0 + d1 * d1).amax(dim=-1).mean(dim=-1).sum(dim=-1)
        assert torch.equal(feat.reward(p, p_prev), first)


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


def test_whitening_decorrelates_and_trials_stay_independent():
    """Correlated features with one dominant common mode come out decorrelated with unit variance; per trial, the
    statistics of trials normalised together equal those of each trial alone (bit for bit)."""
    cfg = feat.NormConfig(whiten_every=250, warmup=10, whiten_floor=1e-9, rate_floor=1e-4)
    g = _gen(5)
    mix = torch.randn(2, 6, 6, generator=g)
    mix[:, 0] *= 10  # a common mode holding most of the variance, as in phi_v
    together = feat.init_norm(6, n_trials=2)
    alone = [feat.init_norm(6, n_trials=1) for _ in range(2)]
    for _ in range(3000):
        x = torch.einsum("bi,bij->bj", torch.randn(2, 6, generator=g), mix) + 3.0
        together = feat.update_norm(cfg, together, x)
        alone = [feat.update_norm(cfg, st, x[i:i + 1]) for i, st in enumerate(alone)]
    for i in range(2):
        assert torch.equal(together.whitener[i:i + 1], alone[i].whitener) and torch.equal(together.cov[i:i + 1], alone[i].cov)
    x = torch.randn(20000, 6, generator=g) @ mix[0] + 3.0  # fresh samples of trial 0's distribution
    st0 = feat.NormState(together.mean[:1].expand(20000, -1), together.var[:1].expand(20000, -1),
                         together.count[:1].expand(20000), None, together.whitener[:1].expand(20000, -1, -1))
    z = feat.normalise(cfg, st0, x)
    cov = torch.cov(z.T)
    assert torch.allclose(torch.diagonal(cov), torch.ones(6), atol=0.15)
    assert (cov - torch.diag(torch.diagonal(cov))).abs().max() < 0.1


def test_the_running_covariance_is_its_first_form_to_float32_round_off():
    """The covariance update as one fused pass per trial (docs/speed.md) equals the form it replaced to float32
    round-off, from the first sample on (two trials, one of them restarted at count 0 midway)."""
    cfg = feat.NormConfig(whiten_every=7, warmup=3, rate_floor=1e-2)
    g = _gen(7)
    st, cov = feat.init_norm(9, n_trials=2), torch.zeros(2, 9, 9)
    for step in range(40):
        if step == 20:  # trial 1 starts again
            st = replace(st, count=torch.tensor([st.count[0], 0]))
        x = torch.randn(2, 9, generator=g) * 3 + 1
        rate = torch.clamp(1.0 / (st.count + 1).to(x.dtype), min=cfg.rate_floor)[:, None]
        diff = x - st.mean
        cov = (1 - rate[..., None]) * cov + (rate * (1 - rate))[..., None] * (diff[:, :, None] * diff[:, None, :])
        cov = torch.where((st.count == 0)[:, None, None], torch.zeros_like(cov), cov)
        st = feat.update_norm(cfg, st, x)
        torch.testing.assert_close(st.cov, cov, rtol=1e-6, atol=1e-6 * float(cov.abs().max()), msg=str(step))


def test_whitening_off_is_the_z_score():
    cfg, cfg_w = feat.NormConfig(warmup=0), feat.NormConfig(warmup=0, whiten_every=10**9)
    st = feat.init_norm(5, n_trials=1)
    g = _gen(6)
    for _ in range(50):
        st = feat.update_norm(cfg, st, torch.randn(1, 5, generator=g))
    x = torch.randn(1, 5, generator=g)
    assert st.cov is None and st.whitener is None
    assert torch.equal(feat.normalise(cfg, st, x), feat.normalise(cfg_w, st, x))  # no whitener yet: z-score
