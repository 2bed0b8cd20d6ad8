"""Fig. 5 grating tuning: the stimulus generator, the statistics, and recovery of a planted stage 2."""

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from pursuit.encoder import features as feat
from pursuit.encoder import gassom as gs
from pursuit.encoder import geometry, pathway
from pursuit.encoder import predictor as pred
from pursuit.encoder.patches import normalise_patches
from pursuit.experiments import tuning as tu
from pursuit.learn.run_config import RunConfig

SMALL_GRID = tu.GratingConfig(wavelengths_px=(5.0, 8.0, 12.0, 16.0), v_max_deg=1.0, v_step_deg=0.5,
                              n_orientations=6, n_phases=4, chunk=200)
# (orientation deg, wavelength px, velocity deg/sample): shifts below half a cycle on both scales, no grid aliases
PLANTED = [(30.0, 12.0, 0.5), (120.0, 16.0, -1.0), (60.0, 8.0, 0.5), (150.0, 16.0, 1.0)]


# ------------------------------------------------------------------------------------------- stimuli
@pytest.mark.parametrize("theta, axis", [(0.0, 1), (90.0, 0)])
def test_grating_moves_along_its_wave_vector(theta, axis):
    f = tu.grating_frames(torch.tensor([7.0]), torch.tensor([theta]), torch.tensor([2.0]), torch.tensor([0.3]),
                          n_frames=2)[0].view(2, 10, 10)
    # +2 px along the wave vector: frame 1 at pixel r equals frame 0 at r - 2 (columns for 0°, rows for 90°)
    moved, ref = (f[1][:, 2:], f[0][:, :-2]) if axis == 1 else (f[1][2:, :], f[0][:-2, :])
    torch.testing.assert_close(moved, ref, atol=1e-5, rtol=0)


def _fit_phase(img: torch.Tensor, lam: float, theta_deg: float) -> tuple[float, float]:
    """Least-squares a·cos(k·r) + b·sin(k·r) on a 10x10 frame: (phase, relative residual)."""
    yy, xx = torch.meshgrid(torch.arange(10.0, dtype=torch.float64), torch.arange(10.0, dtype=torch.float64),
                            indexing="ij")
    th = math.radians(theta_deg)
    arg = 2 * math.pi * (xx * math.cos(th) + yy * math.sin(th)).flatten() / lam
    design = torch.stack([torch.cos(arg), torch.sin(arg)], -1)
    coef = torch.linalg.lstsq(design, img.double()[:, None]).solution[:, 0]
    res = (design @ coef - img.double()).norm() / img.double().norm()
    return math.atan2(-float(coef[1]), float(coef[0])), float(res)


@pytest.mark.parametrize("lam, theta, shift", [(3.0, 15.0, 0.4), (9.5, 100.0, -1.5), (20.0, 170.0, 4.0)])
def test_grating_wavelength_orientation_and_phase_step(lam, theta, shift):
    frames = tu.grating_frames(torch.tensor([lam]), torch.tensor([theta]), torch.tensor([shift]),
                               torch.tensor([0.7]), n_frames=3)[0]
    fits = [_fit_phase(fr, lam, theta) for fr in frames]
    assert max(r for _, r in fits) < 1e-5  # exactly a cosine of this wavelength and orientation
    assert _fit_phase(frames[0], lam, theta + 25.0)[1] > 0.05  # and not of another orientation
    want = -2 * math.pi * shift / lam
    for (a, _), (b, _) in zip(fits, fits[1:]):
        step = (b - a - want + math.pi) % (2 * math.pi) - math.pi
        assert abs(step) < 1e-4
    assert abs(fits[0][0] - 0.7) < 1e-4


def test_grating_pairs_convert_deg_to_px_per_scale():
    grid = tu.grating_grid(SMALL_GRID)
    x_prev, x_now = tu.grating_pairs(SMALL_GRID)
    g = len(grid["velocity_deg"])
    assert x_prev.shape == x_now.shape == (1, 2, g, 100)
    assert g == 5 * 6 * 4 * 4
    i = int(np.flatnonzero((grid["velocity_deg"] == 1.0) & (grid["orientation_deg"] == 60.0)
                           & (grid["wavelength_px"] == 12.0))[1])
    for s, ppd in enumerate((5.0, 2.5)):
        f = tu.grating_frames(torch.tensor([12.0]), torch.tensor([60.0]), torch.tensor([ppd]),
                              torch.tensor([grid["phase_rad"][i]]))[0]
        torch.testing.assert_close(x_now[0, s, i], normalise_patches(f[1]), atol=1e-5, rtol=0)
        torch.testing.assert_close(x_prev[0, s, i], normalise_patches(f[0]), atol=1e-5, rtol=0)


# ------------------------------------------------------------------------------------------- statistics
def test_velocity_variance_by_hand():
    assert tu.velocity_variance(np.array([-1.0, 0.0, 1.0, 2.0])) == pytest.approx(1.25)


def test_preferences_and_dsi_by_hand():
    cfg = tu.GratingConfig(wavelengths_px=(4.0,), v_max_deg=1.0, v_step_deg=1.0, n_orientations=2, n_phases=1)
    resp = torch.full((2, 3, 2, 1), 0.1)
    resp[0, 2, 1, 0], resp[0, 0, 1, 0] = 3.0, 1.0  # node 0: v = +1 at 90°, R(-v) = 1 -> DSI 0.5
    resp[1, 1, 0, 0] = 2.0  # node 1: v = 0 at 0° -> DSI 0
    p = tu.preferences(resp, cfg)
    np.testing.assert_allclose(p["velocity_deg"], [1.0, 0.0])
    np.testing.assert_allclose(p["orientation_deg"], [90.0, 0.0])
    np.testing.assert_allclose(p["dsi"], [0.5, 0.0], atol=1e-12)
    resp[1, 0, 0, 0] = 2.0 * (1 + 1e-7)  # an aliased copy of node 1's stimulus at v = -1: the slower one wins
    np.testing.assert_allclose(tu.preferences(resp, cfg)["velocity_deg"], [1.0, 0.0])
    s = tu.summarise(p, cfg)
    assert s["velocity_variance"] == pytest.approx(0.25)
    assert s["orientation_kl"] == pytest.approx(0.0)
    assert s["mean_dsi"] == pytest.approx(0.25)
    assert s["frac_abs_v_le_0.25"] == pytest.approx(0.5)


# ------------------------------------------------------------------------------------------- planted stage 2
def _tiny_learner(architecture: str):
    enc_cfg = pathway.EncoderConfig(architecture=architecture)
    enc_cfg = replace(enc_cfg, stage2=replace(enc_cfg.stage2, n_nodes=4))
    run_cfg = RunConfig()
    actor = replace(run_cfg.learner.controller.actor, n_visual=8)  # 2 scales x 4 nodes
    run_cfg = replace(run_cfg, learner=replace(run_cfg.learner, encoder=enc_cfg,
                                               controller=replace(run_cfg.learner.controller, actor=actor)))
    gen = torch.Generator().manual_seed(3)
    s1 = gs.init_state(gs.GassomConfig(n_nodes=64, dim=100), 2, gen)  # random stage 1, x2 is 256-d
    enc = pathway.init_encoder(enc_cfg, gen, stage1_state=s1)
    return run_cfg, SimpleNamespace(encoder=enc, proprio_norm=feat.init_norm(16))


def _hand_x2(enc, arch, x_prev, x_now, u):
    """Stage-2 input written out (docs/model.md §3.12 / §7.1): zero-mean unit-norm [p(t); p_hat(t)] or [p(t); p(t-1)]."""
    p_prev, p_now = gs.project(enc.stage1, x_prev), gs.project(enc.stage1, x_now)
    second = pred.predict(enc.predictor, p_prev, u) if arch == "predictive" else p_prev
    return gs.normalise(torch.cat([p_now.flatten(-2), second.flatten(-2)], -1))  # (1,S,G,D)


def _plant(run_cfg, learner, arch):
    """Stage-2 node j spans the inputs of grating PLANTED[j] at phases 0 and 90° (on each scale)."""
    th, lam, v = (torch.tensor([p[i] for p in PLANTED], dtype=torch.float64) for i in range(3))
    u = tu.still_predictor_input(run_cfg, learner)
    cols = []
    for ph in (0.0, math.pi / 2):
        per_scale = [tu.grating_frames(lam, th, v * ppd, torch.full_like(v, ph)) for ppd in (5.0, 2.5)]
        x = normalise_patches(torch.stack(per_scale)[None])  # (1,S,4,2,D)
        cols.append(_hand_x2(learner.encoder, arch, x[:, :, :, 0], x[:, :, :, 1], u)[0])  # (S,4,D)
    bases = geometry.orthonormalise(torch.stack(cols, -1))  # (S,M=4,D,2)
    g = learner.encoder.stage2.gassom
    learner.encoder.stage2.gassom = gs.GassomState(bases=bases, trans=g.trans, trans_stats=g.trans_stats,
                                                   step=g.step)


@pytest.mark.parametrize("arch", ["no_prediction", "predictive"])
def test_planted_direction_selective_nodes_are_recovered(arch):
    run_cfg, learner = _tiny_learner(arch)
    _plant(run_cfg, learner, arch)
    resp = tu.grating_responses(run_cfg, learner, SMALL_GRID)
    assert resp.shape == (2, 4, 5, 6, 4)
    for scale in ("fine", "coarse"):
        res = tu.grating_tuning(run_cfg, learner, scale, SMALL_GRID, responses=resp)
        p = res["prefs"]
        np.testing.assert_allclose(p["orientation_deg"], [t for t, _, _ in PLANTED])
        np.testing.assert_allclose(p["wavelength_px"], [w for _, w, _ in PLANTED])
        np.testing.assert_allclose(p["velocity_deg"], [v for _, _, v in PLANTED])
        np.testing.assert_allclose(p["r_max"], 1.0, atol=1e-4)  # the stimulus lies in the node's subspace
        assert (p["dsi"] > 0.05).all()


def test_plot_tuning_writes_png_pdf_csv(tmp_path):
    run_cfg, learner = _tiny_learner("no_prediction")
    _plant(run_cfg, learner, "no_prediction")
    res = tu.grating_tuning(run_cfg, learner, "fine", SMALL_GRID)
    paths = tu.plot_tuning(res, tmp_path / "tuning.png")
    assert [p.suffix for p in paths] == [".png", ".pdf", ".csv"]
    assert all(p.stat().st_size > 0 for p in paths)
    rows = paths[2].read_text().strip().splitlines()
    assert len(rows) == 1 + 4 and rows[0].startswith("node,velocity_deg")


def test_unaliased_mask_keeps_shifts_below_half_a_wavelength():
    cfg = tu.GratingConfig(wavelengths_px=(3.0, 10.0, 20.0), v_max_deg=2.0, v_step_deg=1.0)
    m = tu.unaliased_mask(cfg, "fine")  # shifts 0, 5, 10 px
    assert m[2].tolist() == [True, True, True] and m[0].tolist() == m[4].tolist() == [False, False, False]
    assert m[1].tolist() == [False, False, True]
    assert tu.unaliased_mask(cfg, "coarse")[0].tolist() == [False, False, True]  # 5 px < 10 px only for 20 px
