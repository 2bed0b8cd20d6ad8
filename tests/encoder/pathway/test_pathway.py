"""The whole visual pathway (docs/model.md §0, §7) for all three architectures, on small stage sizes."""

import io
import math
from dataclasses import replace

import pytest
import torch

from pursuit.config import ConfigError
from pursuit.encoder import cost
from pursuit.encoder import gassom as gs
from pursuit.encoder import pathway as pw
from pursuit.encoder import stage2 as s2

from .gratings import gabor_stage1, grating_windows

ARCHS = ["predictive", "no_prediction", "sparse_coding"]
FORMS = [("predictive", "full"), ("no_prediction", "full"), ("no_prediction", "span"), ("sparse_coding", "full")]


def _cfg(arch: str, form: str = "full") -> pw.EncoderConfig:
    st2 = s2.Stage2Config(n_nodes=16, warmup_it=2, burnin_it=2)
    return pw.EncoderConfig(architecture=arch, stage2=st2, sparse=pw.sc.SparseConfig(n_atoms=16), stage2_form=form)


@pytest.mark.parametrize(("arch", "form"), FORMS)
def test_pathway_smoke_and_round_trip(arch, form):
    g = torch.Generator().manual_seed(0)
    cfg = _cfg(arch, form)
    s1 = gabor_stage1(64, g)
    st = pw.stack_trials([pw.init_encoder(cfg, g, "cpu", s1) for _ in range(2)])
    frames = grating_windows(2, g, n_frames=9)
    u = torch.randn(9, 2, 12, generator=g)
    for t in range(7):
        out, st = pw.encode_step(cfg, st, frames[t], u[t])
        assert out.phi_v.shape == (2, 32) and torch.isfinite(out.phi_v).all() and (out.phi_v >= 0).all()
        assert out.reward.shape == (2,) and torch.isfinite(out.reward).all()
        assert out.valid.tolist() == [t > 0, t > 0]
        assert (out.reward <= 0).all() and (out.reward < 0).all() == (t > 0)
    buf = io.BytesIO()
    torch.save(pw.state_dict(st), buf)
    buf.seek(0)
    st_loaded = pw.load_state(torch.load(buf, weights_only=True))
    a, sa = pw.encode_step(cfg, st, frames[7], u[7])
    b, sb = pw.encode_step(cfg, st_loaded, frames[7], u[7])
    assert torch.equal(a.phi_v, b.phi_v) and torch.equal(a.reward, b.reward)
    assert set(pw.state_dict(sa)) == set(pw.state_dict(sb))
    rep = pw.encoder_report(cfg, sb)
    assert rep["it"] == 8 and (arch == "sparse_coding") == ("s2_overlap" not in rep)


def test_static_scene_reward_zero_and_reset():
    g = torch.Generator().manual_seed(1)
    cfg = _cfg("predictive")
    s1 = gabor_stage1(64, g)
    st = pw.stack_trials([pw.init_encoder(cfg, g, "cpu", s1) for _ in range(2)])
    w = grating_windows(2, g)[0]
    u = torch.zeros(2, 12)
    for _ in range(3):
        out, st = pw.encode_step(cfg, st, w, u)
    assert torch.equal(out.reward, torch.zeros(2))
    out, st = pw.encode_step(cfg, st, torch.roll(w, 2, dims=-1), u)
    assert (out.reward < 0).all()
    st = pw.reset_streams(st, torch.tensor([True, False]))
    out, st = pw.encode_step(cfg, st, torch.roll(w, 4, dims=-1), u)
    assert out.valid.tolist() == [False, True] and out.reward[0] == 0 and out.reward[1] < 0


def test_config_and_flops():
    assert pw.EncoderConfig().architecture == "predictive"
    with pytest.raises(ConfigError):
        pw.EncoderConfig(architecture="nope")
    f = {a: cost.encoder_flops(pw.EncoderConfig(architecture=a)) for a in ARCHS}
    assert f["sparse_coding"] < f["no_prediction"] < f["predictive"]


@pytest.mark.parametrize("arch", ARCHS)
def test_paper_sizes_on_random_windows(arch):
    g = torch.Generator().manual_seed(2)
    cfg = pw.EncoderConfig(architecture=arch)
    st = pw.init_encoder(cfg, g, "cpu", gs.init_state(gs.GassomConfig(), 2, g))
    for _ in range(2):
        out, st = pw.encode_step(cfg, st, torch.rand(1, 2, 55, 55, generator=g), torch.randn(1, 12, generator=g))
    assert out.phi_v.shape == (1, 512) and torch.isfinite(out.phi_v).all() and out.reward.item() < 0


def test_bench_encoder_runs():
    res = cost.bench_encoder(pw.EncoderConfig(), n_iter=2)
    for key in ("stage1_projection_ms", "reward_ms", "predictor_ms", "stage2_encode_ms", "stage2_update_ms",
                "sparse_ms", "encoder_ms"):
        assert res[key] > 0
    assert 500 < res["encoder_mflop"] < 1000 and res["ratio_to_matmul"] > 0
    limits = res["gemm_limits"]
    assert "reward_ms" not in limits and "patches_ms" not in limits  # no matrix products there
    stage1 = limits["stage1_projection_ms"]
    assert [g["shape"] for g in stage1["gemms"]] == [[2, 100, 100, 512]]  # (S, P, d)(d, 2N): one GEMM per scale
    assert stage1["limit_ms"] > 0 and stage1["ratio_to_limit"] > 0
    # the whole encoder also against its limit plus the floor of its other operators (the training row's floor)
    enc = limits["encoder_ms"]
    assert enc["ops"] > 100 and enc["views"] > 0 and enc["op_mbytes"] > 0 and enc["floor_ms"] > 0
    assert enc["ratio_to_limit_and_floor"] == pytest.approx(res["encoder_ms"] / (enc["limit_ms"] + enc["floor_ms"]))
    assert enc["ratio_to_limit_and_floor"] < enc["ratio_to_limit"]
    assert "floor_ms" not in stage1


@pytest.mark.parametrize("architecture, pca_dim, stage1_nodes", [("predictive", 0, 0), ("no_prediction", 0, 0),
                                                                  ("predictive", 256, 0), ("predictive", 32, 64)])
def test_the_counted_arithmetic_is_the_arithmetic_that_runs(architecture, pca_dim, stage1_nodes):
    """encoder_flops counts the matrix work from the shapes; the products one learning step dispatches, recorded,
    add up to the same (the rest of the count is O(D·N) orthonormalisation); also on the PCA-reduced input and on a
    stage-1 sub-lattice (the tests' tiny learner)."""
    cfg = pw.EncoderConfig(architecture=architecture, stage2=s2.Stage2Config(pca_dim=pca_dim), stage1_nodes=stage1_nodes)
    step = cost._bench_parts(cfg, torch.Generator().manual_seed(0), torch.device("cpu"))["encoder_ms"]
    recorded = sum(g.flops for g in cost.record_gemms(step))
    assert recorded == pytest.approx(cost.encoder_flops(cfg), rel=0.01)


def test_record_gemms_sees_through_matmul_and_keeps_the_layout():
    a, b = torch.randn(3, 4, 5), torch.randn(5, 6)
    (mm,) = cost.record_gemms(lambda: a @ b)  # a broadcast matmul runs as one mm
    assert (mm.batch, mm.m, mm.k, mm.n, mm.layout) == (1, 12, 5, 6, "NN")
    (bmm,) = cost.record_gemms(lambda: a @ a.transpose(1, 2))  # a Gram matrix: the second factor a transposed view
    assert (bmm.batch, bmm.m, bmm.k, bmm.n, bmm.layout, bmm.flops) == (3, 4, 5, 4, "NT", 2 * 3 * 4 * 5 * 4)
    assert cost.record_gemms(lambda: (a * 2).sum()) == []
    # the probe multiplies factors laid out as recorded (a transposed view stays one), and gives a finite rate
    factor = cost._factor((bmm.batch, bmm.k, bmm.n), bmm.b_strides, torch.device("cpu"))
    assert factor.stride() == bmm.b_strides and not factor.is_contiguous()
    for g in (mm, bmm):
        assert math.isfinite(cost.gemm_rate(g, n_iter=3)["median"])


@pytest.mark.parametrize("architecture, z_dim", [("no_prediction", 198), ("predictive", 99 + 2 * 256)])
def test_span_form_is_exact(architecture, z_dim):
    """docs/tuning.md §9.1: the span-form stage 2 sees exactly the 1024-d input, rotated (x2 = y·Vᵀ)."""
    g = torch.Generator().manual_seed(5)
    s1 = gs.init_state(gs.GassomConfig(), 2, g)
    st2 = s2.Stage2Config(n_nodes=16, burnin_it=3, belief_reset_it=0, warmup_it=0)
    cfgs = {f: pw.EncoderConfig(architecture=architecture, stage2_form=f, stage2=st2) for f in ("full", "span")}
    sts = {f: pw.init_encoder(c, g, "cpu", s1) for f, c in cfgs.items()}
    sts["span"] = replace(sts["span"], predictor=sts["full"].predictor)  # the same p_hat in both forms
    frames = torch.rand(5, 1, 2, 55, 55, generator=g)
    u = torch.randn(5, 1, 12, generator=g)
    for t in range(4):
        for f in sts:
            _, sts[f] = pw.encode_step(cfgs[f], sts[f], frames[t], u[t])
    lift = sts["span"].stage2_lift
    assert lift.shape == (2, 1024, z_dim)
    assert torch.allclose(lift.transpose(1, 2) @ lift, torch.eye(z_dim).expand(2, -1, -1), atol=1e-4)
    x = pw.extract_patches(frames[4])
    second = torch.randn(1, 2, 100, 512, generator=g) if architecture == "predictive" else pw.extract_patches(frames[3])
    r = torch.cat([x, second], -1)
    for whitened in (False, True):
        y = {f: s2.prepare_input(sts[f].stage2, r, whitened, pw.stage2_config(cfgs[f]).center) for f in sts}
        lifted = torch.einsum("sdr,bspr->bspd", lift, y["span"])
        assert torch.allclose(lifted, y["full"], atol=1e-4), whitened
    assert pw.stage2_bases(sts["span"]).shape == (2, 16, 1024, 2)
    assert cost.encoder_flops(cfgs["span"]) < 0.7 * cost.encoder_flops(cfgs["full"])


def test_the_sparse_coder_has_no_span_form():
    with pytest.raises(ConfigError, match="needs a stage 2"):
        pw.EncoderConfig(architecture="sparse_coding", stage2_form="span")
