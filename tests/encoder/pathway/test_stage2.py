"""Stage 2 (docs/tuning.md §9.4 recipe) on drifting gratings: stays non-collapsed; phases and resets behave."""

from dataclasses import replace

import pytest
import torch

from pursuit.encoder import gassom as gs
from pursuit.encoder import stage2 as s2
from pursuit.encoder.diagnostics import mean_overlap
from pursuit.encoder.patches import extract_patches

from .gratings import gabor_stage1, grating_windows

SMALL = dict(n_nodes=16, warmup_it=0, burnin_it=20, sigma_h0=1.0, sigma_h_tau=100.0, lr_tau=300.0, belief_reset_it=50)


def _run(cfg: s2.Stage2Config, iters: int = 300, n1: int = 64, batch: int = 2):
    g = torch.Generator().manual_seed(0)
    s1 = gabor_stage1(n1, g)
    st = s2.init_stage2(cfg, 2, 4 * n1, batch, g)
    for it in range(iters):
        w = grating_windows(batch, g)
        p0, p1 = gs.project(s1, extract_patches(w[0])), gs.project(s1, extract_patches(w[1]))
        _, st = s2.stage2_step(cfg, st, torch.cat([p1.flatten(-2), p0.flatten(-2)], -1))  # [p(t); p(t-1)], docs/model.md §7.1
        if it == iters - 101:
            _, st = s2.reset_window(st)
    live, _ = s2.reset_window(st)
    return live, mean_overlap(st.gassom.bases), st


def test_recipe_stays_non_collapsed_on_gratings():
    live, overlap, st = _run(s2.Stage2Config(**SMALL))
    print(f"stage 2 on gratings: live {live.tolist()} of 16, overlap {overlap.tolist()}")
    assert (live >= 12).all()
    assert (overlap < 0.3).all()  # random start ~2/256; collapsed runs give 0.7-0.8, unwhitened 0.4
    assert torch.allclose(st.gassom.bases.transpose(-1, -2) @ st.gassom.bases, torch.eye(2).expand(2, 16, 2, 2),
                          atol=1e-4)
    assert st.cov_count.tolist() == [20 * 2 * 100 - 100 * 2] * 2  # first step is fresh (no burn-in sample)


def test_phases_and_resets():
    cfg = s2.Stage2Config(n_nodes=4, warmup_it=2, burnin_it=2, belief_reset_it=3)
    g = torch.Generator().manual_seed(1)
    st = s2.init_stage2(cfg, 2, 8, 2, g, n_patches=5)
    bases0 = st.gassom.bases.clone()
    seen = []
    for _ in range(6):
        seen.append(s2.phase(cfg, st))
        out, st = s2.stage2_step(cfg, st, torch.randn(2, 2, 5, 8, generator=g))
        if seen[-1] != "learn":
            assert torch.equal(st.gassom.bases, bases0)
    assert seen == ["warmup", "warmup", "burnin", "burnin", "learn", "learn"]
    assert st.whitener.shape == (2, 8, 8) and torch.isfinite(st.whitener).all()
    assert bool(st.fresh.all())  # periodic reset after 6 = 2 x 3 iterations
    st = s2.reset_streams(s2.replace(st, fresh=torch.zeros(2, 2, dtype=torch.bool)), torch.tensor([False, True]))
    assert st.fresh.tolist() == [[False, False], [True, True]]  # a (B,) env mask breaks every scale of the env
    assert out.posterior.shape == (2, 2, 5, 4) and torch.allclose(out.posterior.sum(-1), torch.ones(2, 2, 5))


@pytest.mark.parametrize("center", [True, False])
def test_the_eigenproblem_in_the_input_span_gives_the_full_whitening(center):
    """With x2 = r·A and fewer raw than stage-2 dimensions (R < D), solving the burn-in's eigenproblem in the row
    space of A·C gives the W (and the top-k directions) of the D-dimensional eigensolver, to float32 round-off."""
    g = torch.Generator().manual_seed(8)
    s, r_dim, d, n = 2, 9, 24, 400
    a_map = torch.randn(s, r_dim, d, generator=g) * torch.linspace(3.0, 0.1, r_dim)[:, None]
    cfg = s2.Stage2Config(n_nodes=4, center=center, pca_dim=0)
    x2 = torch.randn(s, n, r_dim, generator=g) @ a_map
    y = gs.normalise(x2) if center else x2 / x2.norm(dim=-1, keepdim=True)
    cov, count = (y.double().transpose(1, 2) @ y.double()), torch.full((s,), n)
    span = s2.input_span(cfg, a_map)
    assert span.shape == (s, d, r_dim)
    full, _ = s2.whitening_matrix(cov, count, cfg.whiten_eps)
    reduced, _ = s2.whitening_matrix(cov, count, cfg.whiten_eps, span=span)
    assert torch.allclose(reduced, full, rtol=1e-4, atol=1e-4 * float(full.abs().max()))
    k = 4
    w_full, top_full = s2.whitening_matrix(cov, count, cfg.whiten_eps, k)
    w_red, top_red = s2.whitening_matrix(cov, count, cfg.whiten_eps, k, span=s2.input_span(replace(cfg, pca_dim=k), a_map))
    # the same directions with the same weights; each eigenvector's sign is arbitrary
    assert torch.allclose(top_red @ top_red.transpose(-1, -2), top_full @ top_full.transpose(-1, -2), atol=1e-4)
    assert torch.allclose(w_red.abs(), w_full.abs(), rtol=1e-4, atol=1e-6)
    # no shrinking where there is nothing to gain: no input map, or R >= D, or more directions than R
    assert s2.input_span(cfg, torch.zeros(0)) is None and s2.input_span(cfg, a_map.transpose(1, 2)) is None
    assert s2.input_span(replace(cfg, pca_dim=r_dim + 1), a_map) is None


def test_folded_whitening_is_exact():
    """r·(A·C·W)/|·| equals W·normalise(r·A)/|·| (the fold of centring, normalisation and W into one matrix)."""
    g = torch.Generator().manual_seed(4)
    a_map = torch.randn(2, 12, 20, generator=g, dtype=torch.float32)
    cfg = s2.Stage2Config(n_nodes=4, warmup_it=0, burnin_it=3, belief_reset_it=0)
    st = s2.init_stage2(cfg, 2, 20, 2, g, n_patches=5, in_map=a_map)
    for _ in range(2):  # the first step is fresh (no sample), the second the burn-in's first
        _, st = s2.stage2_step(cfg, st, torch.randn(2, 2, 5, 12, generator=g))
    last = torch.randn(2, 2, 5, 12, generator=g)  # the burn-in's last step: W is made from the sums with it
    y = s2.prepare_input(st, last, whitened=False, center=cfg.center).transpose(0, 1).flatten(1, 2).double()
    cov, count = st.cov + y.transpose(1, 2) @ y, st.cov_count + 2 * 5
    for step in (last, torch.randn(2, 2, 5, 12, generator=g)):
        _, st = s2.stage2_step(cfg, st, step)
    assert st.cov.numel() == 0 and st.cov_count.tolist() == count.tolist()  # the spent sums are not carried on
    r = torch.randn(2, 2, 5, 12, generator=g)
    w, _ = s2.whitening_matrix(cov, count, cfg.whiten_eps)
    ref = gs.normalise(r @ a_map[None]) @ w[None]  # W symmetric
    ref = ref / ref.norm(dim=-1, keepdim=True)
    assert torch.allclose(s2.prepare_input(st, r, whitened=True), ref, atol=1e-4)
