"""The sped-up GASSOM update (K = 2 energy/norm, in-place basis step, denormal-free neighbourhood) and the stage-2
input normalisation equal the previous implementation (kept below as the reference) to float32 rounding."""

from dataclasses import replace

import pytest
import torch

from pursuit.encoder import gassom as gs
from pursuit.encoder import geometry
from pursuit.encoder import stage2 as s2


def _ref_orthonormalise(b):
    rows = b.transpose(-1, -2)
    for sweep in range(2):
        k = rows.shape[-2]
        gram = rows @ rows.transpose(-1, -2)
        eye = torch.eye(k, dtype=rows.dtype)
        far = bool((gram - eye).abs().amax() > 0.05)
        jitter = 1e-12 + 1e-7 * gram.diagonal(dim1=-2, dim2=-1).sum(-1)[..., None, None]
        chol, _ = torch.linalg.cholesky_ex(gram + jitter * eye)
        rows = torch.linalg.solve_triangular(chol, eye.expand_as(gram), upper=False) @ rows
        if sweep == 0 and not far:
            break
    return rows.transpose(-1, -2)


def _ref_update(cfg, st, x, proj, post):
    """The previous gs.update (without the transition EM, which is unchanged)."""
    lr, sigma_h = gs.schedules(cfg, st.step)
    g = torch.exp(-geometry.lattice_dist2(cfg.n_nodes) / (2.0 * sigma_h**2))
    h = post @ g if cfg.winner == "soft" else g[post.argmax(-1)]
    b, s, p, d = x.shape
    n, k = proj.shape[-2:]
    pc = proj.transpose(0, 1).reshape(s, b * p, n, k)
    hs = h.transpose(0, 1).reshape(s, b * p, n)
    w = hs / (pc.norm(dim=-1) + 1e-8)
    if cfg.step_rule == "patch_mean":
        w = w / (b * p)
    elif cfg.step_rule == "per_node":
        w = w / hs.sum(1, keepdim=True).clamp_min(1.0)
    wc = (lr * w)[..., None] * pc
    xs = x.transpose(0, 1).reshape(s, b * p, d)
    xp = torch.bmm(wc.reshape(s, b * p, n * k).transpose(1, 2), xs).view(s * n, k, d)
    m = torch.einsum("sbnk,sbnl->snkl", wc, pc).reshape(s * n, k, k)
    rows = st.bases.transpose(-1, -2).reshape(s * n, k, d)
    new_rows = torch.baddbmm(xp, torch.eye(k) - m, rows).view(s, n, k, d).transpose(-1, -2)
    return replace(st, bases=_ref_orthonormalise(new_rows), step=st.step + 1)


@pytest.mark.parametrize("k", [2, 3])
@pytest.mark.parametrize("step0", [0, 20_000])  # σ_h ≈ 2.3 (dense h) and ≈ 0.3 (h underflows far from winners)
@pytest.mark.parametrize(("rule", "winner"), [("per_node", "hard"), ("patch_sum", "hard"), ("patch_mean", "soft")])
def test_update_matches_previous_implementation(k, step0, rule, winner):
    gen = torch.Generator().manual_seed(3)
    cfg = gs.GassomConfig(n_nodes=36, dim=40, k=k, lr0=0.04, lr_min=0.01, step_rule=rule, winner=winner, prior="uniform",
                          sigma_h0=2.0, sigma_h_min=0.3, sigma_h_tau=1000.0)
    st = gs.init_state(cfg, n_scales=2, gen=gen)
    st = replace(st, step=torch.tensor(step0))
    ref = st
    for _ in range(6):
        x = gs.normalise(torch.randn(2, 2, 7, cfg.dim, generator=gen))
        proj, proj_ref = gs.project(st, x), gs.project(ref, x)
        assert torch.equal(gs.energy(proj), proj.pow(2).sum(-1))
        post = gs.filter(cfg, st, gs.energy(proj), None)
        post_ref = gs.filter(cfg, ref, proj_ref.pow(2).sum(-1), None)
        given = gs.update(cfg, st, x, proj, post, q=gs.energy(proj))  # the caller's energies: the same step
        st = gs.update(cfg, st, x, proj, post)
        assert torch.equal(given.bases, st.bases)
        ref = _ref_update(cfg, ref, x, proj_ref, post_ref)
    assert (st.bases - ref.bases).abs().max() <= 1e-5
    assert torch.equal(st.step, ref.step)


def test_prepare_input_matches_previous_implementation():
    gen = torch.Generator().manual_seed(4)
    st = s2.init_stage2(s2.Stage2Config(n_nodes=4), n_scales=2, dim=12, batch=2, gen=gen, n_patches=3)
    st = replace(st, whitener=torch.randn(2, 12, 12, generator=gen))
    r = torch.randn(2, 2, 3, 12, generator=gen)
    yw = s2._apply(r, st.whitener)
    ref = yw / yw.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    assert torch.equal(s2.prepare_input(st, r, whitened=True), ref)


def _ref_transition_step(cfg, st, prev, post):
    b, s, p, n = post.shape
    a = st.trans
    g0, g1 = prev.transpose(0, 1).reshape(s, b * p, n), post.transpose(0, 1).reshape(s, b * p, n)
    ratio = g1 / torch.bmm(g0, a).clamp_min(1e-30)
    xi = a * torch.bmm(g0.transpose(1, 2), ratio) / (b * p)
    stats = (1.0 - cfg.trans_lr) * st.trans_stats + cfg.trans_lr * xi
    a_new = stats + 1e-8 / n
    return a_new / a_new.sum(-1, keepdim=True), stats


def test_transition_step_and_filter_match_previous_implementation():
    gen = torch.Generator().manual_seed(5)
    cfg = gs.GassomConfig(n_nodes=16, dim=10, prior="learned", trans_lr=0.1)
    st = gs.init_state(cfg, n_scales=2, gen=gen)
    prev = torch.softmax(torch.randn(2, 2, 5, 16, generator=gen), -1)
    q = torch.rand(2, 2, 5, 16, generator=gen)
    pri = torch.bmm(prev.transpose(0, 1).reshape(2, 10, 16), st.trans).clamp_min(1e-30).log()
    ref_post = torch.softmax(gs.beta(cfg) * q + pri.view(2, 2, 5, 16).transpose(0, 1), dim=-1)
    post = gs.filter(cfg, st, q, prev)
    assert torch.equal(post, ref_post)
    trans, stats = gs._transition_step(cfg, st, prev, post)
    ref_a, ref_stats = _ref_transition_step(cfg, st, prev, post)
    assert torch.equal(stats, ref_stats) and torch.equal(trans, ref_a)
    # the filter's prediction step handed to the update: the same update, bit for bit, and the filter's own
    # posterior and prior unchanged by it
    post2, prior = gs.filter_with_prior(cfg, st, q, prev)
    kept = prior.predicted.clone()
    assert torch.equal(post2, post)
    trans2, stats2 = gs._transition_step(cfg, st, prev, post, prior)
    assert torch.equal(stats2, ref_stats) and torch.equal(trans2, ref_a) and torch.equal(prior.predicted, kept)
    x = torch.nn.functional.normalize(torch.randn(2, 2, 5, 10, generator=gen), dim=-1)
    proj = gs.project(st, x)
    post3, prior3 = gs.filter_with_prior(cfg, st, gs.energy(proj), prev)
    with_prior = gs.update(cfg, st, x, proj, post3, prev_belief=prev, prior=prior3)
    without = gs.update(cfg, st, x, proj, post3, prev_belief=prev)
    for name in ("bases", "trans", "trans_stats", "step"):
        assert torch.equal(getattr(with_prior, name), getattr(without, name)), name


def test_win_counts_match_one_hot():
    gen = torch.Generator().manual_seed(6)
    st = s2.init_stage2(s2.Stage2Config(n_nodes=9), n_scales=2, dim=12, batch=3, gen=gen, n_patches=4)
    post = torch.softmax(torch.randn(3, 2, 4, 9, generator=gen), -1)
    _, _, wins = s2._diagnostics(st, post)
    assert torch.equal(wins, torch.nn.functional.one_hot(post.argmax(-1), 9).sum(dim=(0, 2)))


@pytest.mark.parametrize("k", [2, 3])
def test_orthonormalise_matches_previous_implementation(k):
    b = torch.randn(2, 8, 30, k, generator=torch.Generator().manual_seed(7))  # far from orthonormal: two sweeps
    assert (geometry.orthonormalise(b) - _ref_orthonormalise(b)).abs().max() <= 1e-5
    near = _ref_orthonormalise(b) + 1e-3 * b  # one sweep
    assert (geometry.orthonormalise(near) - _ref_orthonormalise(near)).abs().max() <= 1e-6


def test_the_weighted_outer_sum_equals_the_batched_product_it_replaces():
    """M_i = Σ_k λ W_ki p_ki p_kiᵀ from wc = λ W p: the K = 2 form by three summed products equals the permuted
    (K x BP)(BP x K) product to float32 rounding, and is exactly symmetric."""
    gen = torch.Generator().manual_seed(11)
    pc = torch.randn(2, 30, 16, 2, generator=gen)
    wc = torch.rand(2, 30, 16, 1, generator=gen) * pc  # a weight per (scale, sample, node) times p
    m = geometry.weighted_outer_sum(wc, pc)
    ref = torch.bmm(wc.permute(0, 2, 3, 1).reshape(32, 2, 30), pc.permute(0, 2, 1, 3).reshape(32, 30, 2))
    torch.testing.assert_close(m, ref, rtol=1e-5, atol=1e-6)
    assert torch.equal(m, m.transpose(1, 2))
