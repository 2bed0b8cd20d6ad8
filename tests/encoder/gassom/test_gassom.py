"""GASSOM component: batched maths vs a plain loop, invariants, filtering, serialisation, planted recovery."""

from __future__ import annotations

import io

import pytest
import torch
from gassom_planted import match, planted_model, principal_angles_deg, sample
from gassom_reference import ref_filter, ref_project, ref_update
from hypothesis import given, settings
from hypothesis import strategies as st

from pursuit.config import ConfigError, from_dict, to_dict
from pursuit.encoder import gassom as gs


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _max_orth_err(bases: torch.Tensor) -> float:
    k = bases.shape[-1]
    return float((bases.transpose(-1, -2) @ bases - torch.eye(k)).abs().max())


def _tiny(**kw):
    base = dict(n_nodes=4, dim=9, lr0=0.3, lr_min=0.01, sigma_h0=1.0, sigma_h_min=0.3)
    base.update(kw)
    return gs.GassomConfig(**base)


def test_config_validation():
    with pytest.raises(ConfigError, match="perfect square"):
        gs.GassomConfig(n_nodes=10)
    with pytest.raises(ConfigError, match="step_rule"):
        gs.GassomConfig(step_rule="bogus")
    cfg = gs.GassomConfig(n_nodes=16, dim=20, prior="learned")
    assert from_dict(gs.GassomConfig, to_dict(cfg)) == cfg


def test_init_shapes_and_orthonormal():
    cfg = gs.GassomConfig(n_nodes=9, dim=12, prior="learned")
    s = gs.init_state(cfg, 2, _gen())
    assert s.bases.shape == (2, 9, 12, 2) and s.bases.dtype == torch.float32
    assert s.trans.shape == (2, 9, 9) and s.step.dtype == torch.int64 and s.step.shape == (2,)
    assert _max_orth_err(s.bases) < 1e-5
    assert torch.allclose(gs.transition(s).sum(-1), torch.ones(2, 9), atol=1e-5)


def test_fixed_transition_rows_sum_to_one():
    a = gs.fixed_transition(gs.GassomConfig(n_nodes=256))
    assert torch.allclose(a.sum(-1), torch.ones(256), atol=1e-5)
    assert float(a.diagonal().min()) > 0.04  # Gaussian σ_Tr = 1.25 plus uniform ρ = 0.4


@pytest.mark.parametrize("step_rule", ["patch_sum", "patch_mean", "per_node"])
@pytest.mark.parametrize("winner", ["hard", "soft"])
@pytest.mark.parametrize("prior", ["learned", "fixed", "uniform"])
def test_batched_equals_loop(step_rule, winner, prior):
    cfg = _tiny(step_rule=step_rule, winner=winner, prior=prior, trans_lr=0.1)
    s = gs.init_state(cfg, 2, _gen(1))
    s.step = torch.tensor(3)
    x = gs.normalise(torch.randn(2, 2, 3, 9, generator=_gen(2)))
    prev = torch.softmax(torch.randn(2, 2, 3, 4, generator=_gen(3)), -1)
    proj = gs.project(s, x)
    assert torch.allclose(proj, ref_project(s.bases, x), atol=1e-5)
    post = gs.filter(cfg, s, gs.energy(proj), prev)
    assert torch.allclose(post, ref_filter(cfg, s.trans, gs.energy(proj), prev), atol=1e-5)
    new = gs.update(cfg, s, x, proj, post, prev_belief=prev)
    ref_bases, ref_trans = ref_update(cfg, s, x, proj, post, prev)
    assert torch.allclose(new.bases, ref_bases, atol=1e-4)
    assert torch.allclose(new.trans, ref_trans, atol=1e-5)
    assert int(new.step) == 4 and int(s.step) == 3  # a new state; the input state is untouched


def test_update_does_not_mutate_inputs():
    cfg = _tiny(prior="learned")
    s = gs.init_state(cfg, 1, _gen())
    before = {k: v.clone() for k, v in gs.state_dict(s).items()}
    x = gs.normalise(torch.randn(1, 1, 5, 9, generator=_gen(4)))
    p = gs.project(s, x)
    post = gs.filter(cfg, s, gs.energy(p), None)
    gs.update(cfg, s, x, p, gs.filter(cfg, s, gs.energy(p), post), prev_belief=post)
    for k, v in gs.state_dict(s).items():
        assert torch.equal(v, before[k])


@settings(max_examples=40, deadline=None)
@given(
    side=st.integers(1, 3),
    dim=st.integers(3, 12),
    k=st.integers(1, 2),
    n_env=st.integers(1, 2),
    n_scale=st.integers(1, 2),
    n_patch=st.integers(1, 6),
    lr0=st.floats(0.0, 1.0),
    step=st.integers(0, 10_000),
    step_rule=st.sampled_from(["patch_sum", "patch_mean", "per_node"]),
    winner=st.sampled_from(["hard", "soft"]),
    prior=st.sampled_from(["learned", "fixed", "uniform"]),
    seed=st.integers(0, 2**16),
)
def test_bases_stay_orthonormal(side, dim, k, n_env, n_scale, n_patch, lr0, step, step_rule, winner, prior, seed):
    cfg = gs.GassomConfig(n_nodes=side * side, dim=dim, k=min(k, dim - 1), lr0=lr0, step_rule=step_rule,
                          winner=winner, prior=prior)
    s = gs.init_state(cfg, n_scale, _gen(seed))
    s.step = torch.tensor(step)
    x = gs.normalise(torch.randn(n_env, n_scale, n_patch, dim, generator=_gen(seed + 1)))
    belief = None
    for _ in range(3):
        p = gs.project(s, x)
        assert float(gs.energy(p).max()) <= 1.0 + 1e-5  # projection energy ≤ ‖x‖² = 1
        post = gs.filter(cfg, s, gs.energy(p), belief)
        s = gs.update(cfg, s, x, p, post, prev_belief=belief)
        belief = post
        assert _max_orth_err(s.bases) < 1e-4
        assert torch.allclose(gs.transition(s).sum(-1), torch.ones(n_scale, cfg.n_nodes), atol=1e-4)


def test_filter_uniform_prior_is_softmax():
    cfg = gs.GassomConfig(n_nodes=9, dim=10, prior="uniform")
    s = gs.init_state(cfg, 2, _gen())
    q = torch.rand(3, 2, 4, 9, generator=_gen(5))
    belief = torch.softmax(torch.randn(3, 2, 4, 9, generator=_gen(6)), -1)
    want = torch.softmax(gs.beta(cfg) * q, -1)
    assert torch.allclose(gs.filter(cfg, s, q, belief), want, atol=1e-6)
    # any prior with belief None (start / reset) is the flat π = 1/N
    fixed = gs.GassomConfig(n_nodes=9, dim=10, prior="fixed")
    assert torch.allclose(gs.filter(fixed, gs.init_state(fixed, 2, _gen()), q, None), want, atol=1e-6)


def test_filter_prior_carries_belief():
    cfg = gs.GassomConfig(n_nodes=4, dim=10, prior="learned")
    s = gs.init_state(cfg, 1, _gen())
    s.trans = torch.eye(4).mul(0.96).add(0.01)[None]  # very slow chain
    belief = torch.tensor([0.0, 0.0, 1.0, 0.0]).view(1, 1, 1, 4)
    post = gs.filter(cfg, s, torch.zeros(1, 1, 1, 4), belief)  # flat evidence: the prior decides
    assert int(post.argmax()) == 2 and float(post.max()) == pytest.approx(0.97, abs=1e-5)


def test_state_round_trip_weights_only():
    cfg = gs.GassomConfig(n_nodes=9, dim=12, prior="learned")
    s = gs.init_state(cfg, 2, _gen())
    buf = io.BytesIO()
    torch.save(gs.state_dict(s), buf)
    buf.seek(0)
    back = gs.load_state(torch.load(buf, weights_only=True))
    for k, v in gs.state_dict(s).items():
        assert torch.equal(gs.state_dict(back)[k], v)
    assert back.step.dtype == torch.int64


def test_schedules_decay_to_floor():
    cfg = gs.GassomConfig(lr0=0.08, lr_min=1e-4, lr_tau=100.0, sigma_h0=2.0, sigma_h_min=0.5, sigma_h_tau=100.0)
    lr0, sig0 = gs.schedules(cfg, torch.tensor(0))
    lr1, sig1 = gs.schedules(cfg, torch.tensor(10_000))
    assert float(lr0) == pytest.approx(0.0801) and float(sig0) == pytest.approx(2.5)
    assert float(lr1) == pytest.approx(1e-4) and float(sig1) == pytest.approx(0.5)


def _learn_planted(winner: str, prior: str, seed: int, n_steps: int = 1500):
    """Learn N=16, D=20 from the generative model with a slow chain (self-transition 0.95)."""
    n, d, k, p = 16, 20, 2, 50
    gen = _gen(seed)
    planted, a = planted_model(n, d, k, gen, self_p=0.95)
    xs, _ = sample(planted, a, p, n_steps, gen)
    cfg = gs.GassomConfig(n_nodes=n, dim=d, step_rule="per_node", winner=winner, prior=prior, lr0=0.2,
                          lr_min=0.02, lr_tau=300.0, sigma_h0=1.0 if winner == "hard" else 0.5, sigma_h_min=0.01,
                          sigma_h_tau=200.0, trans_lr=0.02)
    s = gs.init_state(cfg, 1, _gen(seed + 100))
    belief = None
    for x in xs:
        x = x[None, None]
        proj = gs.project(s, x)
        post = gs.filter(cfg, s, gs.energy(proj), belief)
        s = gs.update(cfg, s, x, proj, post, prev_belief=belief)
        belief = post
    perm = match(s.bases[0], planted)
    ang = torch.stack([principal_angles_deg(s.bases[0, perm[i]], planted[i]) for i in range(n)])  # (N,K)
    return ang, float(gs.transition(s)[0].diagonal().mean())


def test_planted_recovery_soft():
    ang, self_mass = _learn_planted("soft", "learned", seed=2)
    worst = ang.max(-1).values
    print(f"planted soft: mean angle {ang.mean():.1f} deg, {int((worst < 10).sum())}/16 within 10 deg, "
          f"self-transition {self_mass:.3f} (planted 0.95)")
    assert float(ang.mean()) < 10.0
    assert int((worst < 10).sum()) >= 13
    assert self_mass > 0.85


def test_planted_recovery_hard_and_slowness_helps():
    ang, self_mass = _learn_planted("hard", "learned", seed=0)
    ang_u, _ = _learn_planted("hard", "uniform", seed=0)
    worst = ang.max(-1).values
    print(f"planted hard: mean angle {ang.mean():.1f} deg (uniform prior {ang_u.mean():.1f}), median worst "
          f"{worst.median():.1f}, {int((worst < 10).sum())}/16 within 10 deg, self-transition {self_mass:.3f}")
    assert float(worst.median()) < 5.0
    assert float(ang.mean()) < 20.0
    assert int((worst < 10).sum()) >= 8  # hard competitive learning leaves a few planted subspaces shared
    assert self_mass > 0.75  # learned A recovers the slow chain (uniform init 1/16 = 0.06)
    assert float(ang.mean()) < float(ang_u.mean())  # the temporal prior (slowness) helps recovery


def test_a_state_written_with_log_a_loads_as_the_a_it_used():
    """Files written before 2026-12-24 hold log A; their code took exp(log A) at every step, so that is A now."""
    cfg = gs.GassomConfig(n_nodes=9, dim=12, prior="learned")
    s = gs.init_state(cfg, 2, _gen())
    old = {k: v for k, v in gs.state_dict(s).items() if k != "trans"} | {"log_trans": s.trans.log()}
    loaded = gs.load_state(old)
    assert torch.equal(loaded.trans, s.trans.log().exp()) and torch.equal(loaded.bases, s.bases)
    assert torch.equal(gs.load_state(gs.state_dict(s)).trans, s.trans)  # written now: A itself, bit for bit
