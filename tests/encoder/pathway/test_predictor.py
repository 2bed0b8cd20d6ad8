"""Prediction module (Eq. 3, docs/model.md §4): batched = loop over nodes, identity at init, learns a planted rotation."""

from dataclasses import replace

import pytest
import torch

from pursuit.encoder import predictor as pr


def _rot(angle: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


def test_identity_at_init():
    g = torch.Generator().manual_seed(0)
    st = pr.init_predictor(pr.PredictorConfig(init_out_scale=0.0), 2, 4, g)
    p_prev = torch.randn(3, 2, 5, 4, 2, generator=g)
    assert torch.allclose(pr.predict(st, p_prev, torch.randn(3, 12, generator=g)), p_prev)


def _loop_reference(st, p_prev, p, u, eta):
    """Plain per-network autograd SGD (float64), one node at a time."""
    s_n, n_n = st.w1.shape[:2]
    out = {k: getattr(st, k).clone() for k in ("w1", "b1", "w2", "b2")}
    preds = torch.zeros_like(p)
    for s in range(s_n):
        for n in range(n_n):
            w1, b1, w2, b2 = (getattr(st, k)[s, n].clone().requires_grad_() for k in ("w1", "b1", "w2", "b2"))
            loss = 0.0
            for b in range(p.shape[0]):
                m = (torch.tanh(u[b] @ w1 + b1) @ w2 + b2).view(2, 2)
                ph = p_prev[b, s, :, n] @ m.T  # (P,2)
                preds[b, s, :, n] = ph.detach()
                loss = loss + (ph - p[b, s, :, n]).square().sum(-1).mean() / p.shape[0]
            loss.backward()
            for k, t in zip(("w1", "b1", "w2", "b2"), (w1, b1, w2, b2)):
                out[k][s, n] = t.detach() - eta[s, n] * t.grad
    return preds, out


@pytest.mark.parametrize("n_envs", [1, 2])  # one env takes the fused addcmul update, several the einsum
def test_batched_equals_loop_over_nodes(n_envs):
    g = torch.Generator().manual_seed(1)
    cfg = pr.PredictorConfig(step_rule="per_node", eta0=0.3, init_out_scale=0.3, n_hidden=5)
    st = pr.init_predictor(cfg, 2, 3, g)
    st = replace(st, **{k: getattr(st, k).double() for k in ("w1", "b1", "w2", "b2")})
    p_prev = torch.randn(n_envs, 2, 4, 3, 2, generator=g, dtype=torch.float64)
    p = torch.randn(n_envs, 2, 4, 3, 2, generator=g, dtype=torch.float64)
    u = torch.randn(n_envs, 12, generator=g, dtype=torch.float64)
    fwd = pr.forward(st, p_prev, u)
    new = pr.update_predictor(cfg, st, fwd, p_prev, p, u)
    w = torch.full((n_envs, 2), 1.0 / n_envs, dtype=torch.float64)  # (B,S) env weights
    eta = pr._step_size(cfg, p_prev, fwd.hidden, pr.per_scale_input(u, 2), w)[..., 0, 0]
    preds, ref = _loop_reference(st, p_prev, p, u, eta)
    assert torch.allclose(fwd.p_hat, preds, atol=1e-12)
    for k in ("w1", "b1", "w2", "b2"):
        assert torch.allclose(getattr(new, k), ref[k], atol=1e-10), k


def test_learns_planted_rotation():
    """p(t) = R(a·u) p(t-1): the angle is a linear function of the input; the networks must find it."""
    g = torch.Generator().manual_seed(2)
    cfg = pr.PredictorConfig()
    s_n, n_n, n_p = 2, 4, 50
    st = pr.init_predictor(cfg, s_n, n_n, g)
    a = 0.3 * torch.randn(12, generator=g)
    cos_hat, cos_id = [], []
    for it in range(1500):
        u = 0.7 * torch.randn(1, 12, generator=g)
        p_prev = 0.15 * torch.randn(1, s_n, n_p, n_n, 2, generator=g)
        p = torch.einsum("bkl,bspnl->bspnk", _rot(u @ a), p_prev)
        fwd = pr.forward(st, p_prev, u)
        if it >= 1300:
            cos_hat.append(pr.cosine(fwd.p_hat, p).mean())
            cos_id.append(pr.cosine(p_prev, p).mean())
        st = pr.update_predictor(cfg, st, fwd, p_prev, p, u)
    c_hat, c_id = torch.stack(cos_hat).mean().item(), torch.stack(cos_id).mean().item()
    print(f"planted rotation: cos(p_hat, p) = {c_hat:.4f}, identity {c_id:.4f}")
    assert c_hat > 0.95 and c_hat > c_id + 0.1
    assert torch.isfinite(st.w1).all() and st.step.tolist() == [1500, 1500]


def test_mask_skips_envs():
    g = torch.Generator().manual_seed(3)
    cfg = pr.PredictorConfig()
    st = pr.init_predictor(cfg, 2, 3, g)
    p_prev, p = torch.randn(2, 2, 4, 3, 2, generator=g), torch.randn(2, 2, 4, 3, 2, generator=g)
    u = torch.randn(2, 12, generator=g)
    mask = torch.tensor([True, False])
    a = pr.update_predictor(cfg, st, pr.forward(st, p_prev, u), p_prev, p, u, mask)
    b = pr.update_predictor(cfg, st, pr.forward(st, p_prev[:1], u[:1]), p_prev[:1], p[:1], u[:1])
    assert torch.allclose(a.w1, b.w1, atol=1e-6) and torch.allclose(a.b2, b.b2, atol=1e-6)


def test_scale_mask_keeps_the_other_scale_exactly():
    """Independent trials along S: a scale without samples keeps its parameters bit for bit, the other one
    learns exactly as when it is updated alone."""
    g = torch.Generator().manual_seed(4)
    cfg = pr.PredictorConfig()
    st = pr.init_predictor(cfg, 2, 3, g)
    p_prev, p = torch.randn(1, 2, 4, 3, 2, generator=g), torch.randn(1, 2, 4, 3, 2, generator=g)
    u = torch.randn(1, 2, 12, generator=g)
    mask = torch.tensor([[True, False]])
    a = pr.update_predictor(cfg, st, pr.forward(st, p_prev, u), p_prev, p, u, mask)
    both = pr.update_predictor(cfg, st, pr.forward(st, p_prev, u), p_prev, p, u)
    for k in ("w1", "b1", "w2", "b2"):
        assert torch.equal(getattr(a, k)[1], getattr(st, k)[1]) and torch.equal(getattr(a, k)[0], getattr(both, k)[0])
    assert a.step.tolist() == [1, 0]


def test_the_prediction_gain_is_its_first_form_bit_for_bit():
    """Products on the interleaved pairs and |p|² shared (docs/speed.md) round as the strided-halves form."""
    def first_cosine(a, b, eps=1e-24):
        a0, a1, b0, b1 = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
        return (a0 * b0 + a1 * b1) * torch.rsqrt(((a0 * a0 + a1 * a1) * (b0 * b0 + b1 * b1)).clamp_min(eps))

    g = torch.Generator().manual_seed(4)
    for shape in ((1, 2, 100, 256, 2), (3, 2, 7, 5, 2)):
        p_hat, p_prev, p = (torch.randn(*shape, generator=g) for _ in range(3))
        p[0, 0, 0, 0] = 0.0  # a zero projection: the clamp
        mask = torch.rand(shape[0], 2, generator=g) > 0.3
        gain = (first_cosine(p_hat, p) - first_cosine(p_prev, p)).mean(dim=(2, 3))
        m = mask.to(gain.dtype)
        assert torch.equal(pr.prediction_gain(p_hat, p_prev, p, mask), (gain * m).sum(0) / m.sum(0).clamp_min(1.0))
        assert torch.equal(pr.cosine(p_hat, p), first_cosine(p_hat, p))


def test_the_per_node_step_is_its_component_form_bit_for_bit():
    """The step's |p(t-1)|² from one contiguous square and the pair's sum rounds as the strided component form."""
    g = torch.Generator().manual_seed(5)
    cfg = pr.PredictorConfig()
    st = pr.init_predictor(cfg, 2, 6, g)
    p_prev, u = torch.randn(3, 2, 5, 6, 2, generator=g), pr.per_scale_input(torch.randn(3, 12, generator=g), 2)
    w = torch.rand(3, 2, generator=g)
    hidden = pr.forward(st, p_prev, u).hidden
    q0, q1 = p_prev[..., 0], p_prev[..., 1]
    power = (w[:, :, None] * (q0 * q0 + q1 * q1).sum(2)).sum(0) / p_prev.shape[2]
    h2, u2 = torch.einsum("bs,bsnh->sn", w, hidden.square()), (w * u.square().sum(-1)).sum(0)[:, None]
    first = cfg.eta0 / ((2 * power).clamp_min(cfg.power_floor) * (1 + h2 + u2))
    assert torch.equal(pr._step_size(cfg, p_prev, hidden, u, w)[..., 0, 0], first)


@pytest.mark.parametrize("n_envs", [1, 3])
def test_the_hidden_weights_keep_their_memory_order_and_any_order_gives_the_same_step(n_envs):
    """w1 is held in (S,I,N,H) memory order (a GEMM on a view in the forward pass); the SGD step keeps that order,
    and a w1 in plain (S,N,I,H) order, as older checkpoints hold it, gives the same prediction and step bit for bit."""
    g = torch.Generator().manual_seed(3)
    cfg = pr.PredictorConfig(init_out_scale=0.1)
    st = pr.init_predictor(cfg, 2, 6, g)
    assert st.w1.permute(0, 2, 1, 3).is_contiguous()  # (S,I,N,H) in memory
    plain = replace(st, w1=st.w1.contiguous())
    p_prev = torch.randn(n_envs, 2, 5, 6, 2, generator=g)
    p, u = p_prev + 0.1 * torch.randn(p_prev.shape, generator=g), torch.randn(n_envs, 12, generator=g)
    reference = torch.einsum("bsi,snih->bsnh", pr.per_scale_input(u, 2), st.w1)
    steps = []
    for state in (st, plain):
        fwd = pr.forward(state, p_prev, u)
        assert torch.equal(pr._hidden_input(pr.per_scale_input(u, 2), state.w1), reference)
        steps.append((fwd.p_hat, pr.update_predictor(cfg, state, fwd, p_prev, p, u)))
    assert torch.equal(steps[0][0], steps[1][0])
    for k in ("w1", "b1", "w2", "b2"):
        assert torch.equal(getattr(steps[0][1], k), getattr(steps[1][1], k)), k
    assert steps[0][1].w1.stride() == st.w1.stride()  # the step keeps the order
