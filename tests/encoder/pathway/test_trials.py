"""Independent trials along the scale axis: B trials encoded together give, trial by trial, exactly (bit for bit)
what each gives alone, through the warm-up, burn-in and learning phases and with resets in one trial only."""

import pytest
import torch

from pursuit.encoder import gassom as gs
from pursuit.encoder import pathway as pw
from pursuit.encoder import stage2 as s2

from .gratings import gabor_stage1, grating_windows

FORMS = [("predictive", "full"), ("predictive", "span"), ("predictive", "pca"), ("no_prediction", "full"),
         ("sparse_coding", "full")]


def _cfg(arch: str, form: str) -> pw.EncoderConfig:
    """``form`` "pca": the full form on the top 32 principal directions (``stage2.pca_dim``)."""
    st2 = s2.Stage2Config(n_nodes=16, warmup_it=2, burnin_it=3, belief_reset_it=7, pca_dim=32 if form == "pca" else 0)
    return pw.EncoderConfig(architecture=arch, stage2=st2, sparse=pw.sc.SparseConfig(n_atoms=16),
                            stage2_form="full" if form == "pca" else form)


def _assert_same_state(a, b, where=""):
    for k, v in pw.state_dict(a).items():
        w = pw.state_dict(b)[k]
        if isinstance(v, dict):
            _assert_same_state(getattr(a, k), getattr(b, k), f"{where}{k}.")
        else:
            assert torch.equal(v, w), f"{where}{k}"


@pytest.mark.parametrize(("arch", "form"), FORMS)
def test_trials_together_equal_trials_alone(arch, form):
    g = torch.Generator().manual_seed(0)
    cfg = _cfg(arch, form)
    s1 = gabor_stage1(64, g)
    seeds = [11, 12, 13]
    alone = [pw.init_encoder(cfg, torch.Generator().manual_seed(s), "cpu", s1) for s in seeds]
    together = pw.stack_trials(alone)
    n_steps = 14
    frames = torch.stack([grating_windows(1, torch.Generator().manual_seed(s), n_frames=n_steps)[:, 0] for s in seeds], 1)
    u = torch.randn(n_steps, 3, 12, generator=g)
    resets = {5: [False, True, False], 9: [True, False, False]}  # streams break in one trial at a time
    for t in range(n_steps):
        if t in resets:
            mask = torch.tensor(resets[t])
            together = pw.reset_streams(together, mask)
            alone = [pw.reset_streams(st, mask[i:i + 1]) for i, st in enumerate(alone)]
        out, together = pw.encode_step(cfg, together, frames[t], u[t])
        for i in range(3):
            out_i, alone[i] = pw.encode_step(cfg, alone[i], frames[t, i:i + 1], u[t, i:i + 1])
            assert torch.equal(out.phi_v[i:i + 1], out_i.phi_v), (t, i)
            assert torch.equal(out.reward[i:i + 1], out_i.reward) and out.valid[i] == out_i.valid[0]
            for k, v in out_i.diagnostics.items():
                assert torch.equal(out.diagnostics[k][i:i + 1], v), (t, i, k)
    assert (out.phi_v[0] != out.phi_v[1]).any()  # the trials really differ
    for i in range(3):
        _assert_same_state(pw.select_trial(together, i), alone[i])
    if together.stage2 is not None:
        assert s2.phase(cfg.stage2 if arch != "predictive" else pw.stage2_config(cfg), together.stage2) == "learn"


def test_stack_refuses_trials_at_different_iterations():
    g = torch.Generator().manual_seed(1)
    cfg = _cfg("predictive", "full")
    s1 = gabor_stage1(64, g)
    a, b = pw.init_encoder(cfg, g, "cpu", s1), pw.init_encoder(cfg, g, "cpu", s1)
    _, a = pw.encode_step(cfg, a, grating_windows(1, g)[0], torch.zeros(1, 12))
    with pytest.raises(ValueError, match="same iteration"):
        pw.stack_trials([a, b])
    with pytest.raises(ValueError, match="holds 2 trial"):
        pw.encode_step(cfg, pw.stack_trials([b, b]), grating_windows(1, g)[0], torch.zeros(1, 12))


def test_every_state_field_declares_how_trials_are_held(monkeypatch):
    """A field added to a state without a layout must fail loudly, not be stacked along a guessed axis."""
    from dataclasses import fields

    nested = {pw.EncoderState: {"stage1", "predictor", "stage2", "sparse"}, s2.Stage2State: {"gassom"}}
    for cls, layout in pw._TRIAL_LAYOUT.items():
        assert set(layout) | nested.get(cls, set()) == {f.name for f in fields(cls)}, cls.__name__
    g = torch.Generator().manual_seed(0)
    state = pw.init_encoder(pw.EncoderConfig(), g, "cpu", gs.init_state(gs.GassomConfig(), 2, g))
    monkeypatch.setitem(pw._TRIAL_LAYOUT, pw.EncoderState, {k: v for k, v in pw._TRIAL_LAYOUT[pw.EncoderState].items()
                                                            if k != "x_prev"})
    with pytest.raises(TypeError, match="EncoderState.x_prev has no trial layout"):
        pw.stack_trials([state, state])


@pytest.mark.parametrize("n_trials", [1, 3])
def test_stacked_trials_keep_the_memory_order_the_hot_paths_read(n_trials):
    """The predictor's hidden weights stay in (S,I,N,H) memory order and the stage-1 bases in theirs when trials are
    stacked (one trial too, as the training loop stacks it): the forward pass reads both as GEMM operands on a
    view, where the plain order made it copy them every step."""
    g = torch.Generator().manual_seed(2)
    cfg = _cfg("predictive", "full")
    s1 = gabor_stage1(64, g)
    alone = [pw.init_encoder(cfg, torch.Generator().manual_seed(s), "cpu", s1) for s in range(n_trials)]
    together = pw.stack_trials(alone)
    w1 = together.predictor.w1
    assert w1.permute(0, 2, 1, 3).is_contiguous() and w1.stride() != w1.contiguous().stride()
    order = [sorted(range(4), key=lambda d: -b.stride(d)) for b in (together.stage1.bases, alone[0].stage1.bases)]
    assert order[0] == order[1]
    for k, st in enumerate(alone):  # the same values as a plain concatenation
        assert torch.equal(w1[2 * k:2 * k + 2], st.predictor.w1)
