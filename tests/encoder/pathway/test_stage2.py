"""Stage 2 (docs/tuning.md §9.4 recipe) on drifting gratings: stays non-collapsed; phases and resets behave."""

from dataclasses import replace

import pytest
import torch

from pursuit.encoder import gassom as gs
from pursuit.encoder import stage2 as s2
from pursuit.encoder import whitening as wh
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


def _folded_reference(a_map: torch.Tensor, y: torch.Tensor, eps: float, center: bool, k: int = 0):
    """A·C·W (or A·C·W_k and V_k) the long way: whitening_matrix on the D-coordinate sums of y (S,n,D)."""
    cov, count = y.double().transpose(1, 2) @ y.double(), torch.full((y.shape[0],), y.shape[1])
    w, top = wh.whitening_matrix(cov, count, eps, k)
    return a_map @ ((w - w.mean(dim=1, keepdim=True)) if center else w), top


@pytest.mark.parametrize("center", [True, False])
@pytest.mark.parametrize("k", [0, 4])
def test_the_whitener_from_sums_in_the_raw_inputs_coordinates_is_the_full_forms(center, k):
    """Σ u uᵀ with u = r/|r·A·C| (R × R) gives the folded whitener A·C·W (and V_k) of the D × D sums of y yᵀ."""
    g = torch.Generator().manual_seed(8)
    s, r_dim, d, n = 2, 9, 24, 400
    a_map = torch.randn(s, r_dim, d, generator=g) * torch.linspace(3.0, 0.1, r_dim)[:, None]
    r = torch.randn(s, n, r_dim, generator=g)
    fold = wh.folded_map(a_map, center)
    u = r / (r @ fold).norm(dim=-1, keepdim=True)
    assert wh.sums_in_input(a_map, d, k) and not wh.sums_in_input(a_map, d, r_dim + 1)
    w, top = wh.folded_whitener(u.double().transpose(1, 2) @ u.double(), torch.full((s,), n), 1e-3, k, fold)
    ref, ref_top = _folded_reference(a_map, u @ fold, 1e-3, center, k)
    assert w.shape == ref.shape == (s, r_dim, k or d)
    if k:  # each eigenvector's sign is arbitrary
        assert torch.allclose(top @ top.transpose(-1, -2), ref_top @ ref_top.transpose(-1, -2), atol=1e-4)
        w, ref = w.abs(), ref.abs()
    assert torch.allclose(w, ref, rtol=1e-4, atol=1e-4 * float(ref.abs().max()))


@pytest.mark.parametrize("d_sums", [False, True], ids=["input_coordinates", "older_d_coordinate_sums"])
def test_folded_whitening_is_exact(d_sums):
    """r·(A·C·W)/|·| equals W·normalise(r·A)/|·| (the fold of centring, normalisation and W into one matrix), whether
    the burn-in sums in the raw input's 12 coordinates or, as a state written before those sums did, in all 20."""
    g = torch.Generator().manual_seed(4)
    a_map = torch.randn(2, 12, 20, generator=g, dtype=torch.float32)
    cfg = s2.Stage2Config(n_nodes=4, warmup_it=0, burnin_it=3, belief_reset_it=0)
    st = s2.init_stage2(cfg, 2, 20, 2, g, n_patches=5, in_map=a_map)
    assert st.cov.shape == (2, 12, 12)
    if d_sums:
        st = replace(st, cov=torch.zeros(2, 20, 20, dtype=torch.float64))
    ys = []
    for it in range(4):  # the first step is fresh (no sample), the next two the burn-in's; W is made at the third
        step = torch.randn(2, 2, 5, 12, generator=g)
        if it in (1, 2):
            ys.append(s2.prepare_input(st, step, whitened=False, center=cfg.center))
        _, st = s2.stage2_step(cfg, st, step)
    y = torch.cat(ys, dim=2).transpose(0, 1).flatten(1, 2)  # (S, 2 steps · B · P, D)
    assert st.cov.numel() == 0 and st.cov_count.tolist() == [y.shape[1]] * 2  # the spent sums are not carried on
    ref_w, _ = _folded_reference(a_map, y, cfg.whiten_eps, cfg.center)
    assert torch.allclose(st.whitener, ref_w, rtol=1e-4, atol=1e-4 * float(ref_w.abs().max()))
    r = torch.randn(2, 2, 5, 12, generator=g)
    w, _ = wh.whitening_matrix(y.double().transpose(1, 2) @ y.double(), st.cov_count, cfg.whiten_eps)
    ref = gs.normalise(r @ a_map[None]) @ w[None]  # W symmetric
    ref = ref / ref.norm(dim=-1, keepdim=True)
    assert torch.allclose(s2.prepare_input(st, r, whitened=True), ref, atol=1e-4)
