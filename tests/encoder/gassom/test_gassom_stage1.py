"""Stage-1 stimulus pipeline, a tiny pre-training run, the shipped bases and the basis figure."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pursuit.config import ConfigError
from pursuit.encoder import diagnostics as dg
from pursuit.encoder import gassom as gs
from pursuit.encoder import stage1


def _noise_image(seed=0, size=160):
    return np.random.default_rng(seed).random((size, size)).astype(np.float32)


def test_whiten_zscores_and_flattens():
    img = stage1.load_images(("camera",))[0]
    w = stage1.whiten(img)
    assert w.shape == img.shape and abs(w.mean()) < 1e-4 and w.std() == pytest.approx(1.0, rel=1e-4)

    def hi_lo(a):  # power ratio of a high band to a low band
        p = np.abs(np.fft.fft2(a - a.mean())) ** 2
        f = np.hypot(*np.meshgrid(np.fft.fftfreq(a.shape[0]), np.fft.fftfreq(a.shape[1]), indexing="ij"))
        return p[(f > 0.2) & (f < 0.3)].mean() / p[(f > 0.02) & (f < 0.05)].mean()

    assert hi_lo(w) > 20 * hi_lo(img)  # the 1/f² photo spectrum becomes much flatter


def test_windows_match_slices_and_rotate():
    img = _noise_image()
    c = np.array([[80.0, 81.0]])  # window centre between pixels 54 and 55 of the window
    win = stage1.windows(img, c - 0.5)[0]
    assert np.allclose(win, img[25:135, 26:136], atol=1e-6)
    rot = stage1.windows(img, c - 0.5, angle_rad=np.pi / 2)[0]
    assert np.allclose(np.rot90(rot, 1), win, atol=1e-5) or np.allclose(np.rot90(rot, -1), win, atol=1e-5)


def test_patches_layout_and_norm():
    win = torch.arange(55 * 55, dtype=torch.float32).view(1, 55, 55) ** 1.5
    x = stage1.patches(win)
    assert x.shape == (1, 100, 100)
    assert torch.allclose(x.norm(dim=-1), torch.ones(1, 100), atol=1e-5)
    assert torch.allclose(x.mean(-1), torch.zeros(1, 100), atol=1e-6)
    raw = torch.nn.functional.unfold(win[:, None], 10, stride=5)[0].T  # (P,D)
    assert torch.equal(raw[1], win[0, 0:10, 5:15].reshape(-1))  # patch 1 = row 0, column 5 (row-major)


def test_tiny_pretrain_runs():
    cfg = stage1.Stage1Config(gassom=gs.GassomConfig(n_nodes=16), n_updates=30, frames_per_image=12)
    state = stage1.pretrain(cfg, [_noise_image(1, 300)], seed=3, progress=False)
    assert state.bases.shape == (2, 16, 100, 2) and state.step.tolist() == [30, 30]
    err = (state.bases.transpose(-1, -2) @ state.bases - torch.eye(2)).abs().max()
    assert float(err) < 1e-4


def test_stimulus_chunks_shape():
    cfg = stage1.Stage1Config(n_updates=25, frames_per_image=10)
    chunks = list(stage1.stimulus_chunks(cfg, [_noise_image(2, 300)], seed=0))
    assert [c.shape[0] for c in chunks] == [10, 10, 5] and chunks[0].shape[1:] == (2, 100, 100)


def test_shipped_bases_meet_stage1_criteria():
    state = stage1.load_shipped_bases()
    assert state.bases.shape == (2, 256, 100, 2) and state.bases.dtype == torch.float32
    assert float((state.bases.transpose(-1, -2) @ state.bases - torch.eye(2)).abs().max()) < 1e-4
    for name, rep in dg.stage1_report(state.bases).items():
        assert all(dg.accepts(rep).values()), (name, rep)


def test_shipped_metadata():
    import importlib.resources

    ref = importlib.resources.files("pursuit") / "data" / stage1.SHIPPED
    with importlib.resources.as_file(ref) as path:
        _, meta = stage1.load_bases(path)
    assert {"seed", "config", "images", "report"} <= set(meta)


def test_plot_bases(tmp_path):
    from pursuit.reports.bases import basis_mosaic, plot_bases

    state = gs.init_state(gs.GassomConfig(n_nodes=16), 2, torch.Generator().manual_seed(0))
    mosaic = basis_mosaic(state.bases[0].numpy())
    assert mosaic.shape == (4 * 11 + 1, 4 * 11 + 1)
    paths = plot_bases(state, tmp_path / "b.png")
    assert all(p.exists() and p.stat().st_size > 1000 for p in paths)


def test_sub_lattice_keeps_every_strided_node_in_the_storage_layout_and_refuses_what_is_not_one():
    state = gs.init_state(gs.GassomConfig(n_nodes=16, dim=6), 2, torch.Generator().manual_seed(0))
    sub = stage1.sub_lattice(state, 4)  # the 2 x 2 sub-lattice of the 4 x 4: nodes (0,0), (0,2), (2,0), (2,2)
    assert torch.equal(sub.bases, state.bases[:, [0, 2, 8, 10]])
    assert sub.bases.transpose(-1, -2).is_contiguous()  # as GassomState stores bases (no copy per projection)
    kept = state.trans[:, [0, 2, 8, 10]][:, :, [0, 2, 8, 10]]
    assert torch.allclose(sub.trans, kept / kept.sum(-1, keepdim=True)) and torch.equal(sub.step, state.step)
    assert stage1.sub_lattice(state, 16) is state
    for n in (3, 9, 0):  # not square, not dividing the side, empty
        with pytest.raises(ConfigError, match="sub-lattice"):
            stage1.sub_lattice(state, n)


def test_an_encoders_stage1_sub_lattice_and_the_settings_it_refuses():
    from pursuit.encoder.pathway import EncoderConfig, init_encoder

    enc = init_encoder(EncoderConfig(stage1_nodes=64), torch.Generator().manual_seed(0))
    assert enc.stage1.bases.shape == (2, 64, 100, 2) and enc.p_prev.shape[-2] == 64
    with pytest.raises(ConfigError, match="stage1_nodes = 48 .* one of 0, 1, 4, 16, 64, 256"):
        EncoderConfig(stage1_nodes=48)  # refused before a run folder is made
    small = gs.init_state(gs.GassomConfig(n_nodes=16), 2, torch.Generator().manual_seed(0))
    with pytest.raises(ConfigError, match="learner.encoder.stage1_nodes: 64 nodes are not .* 4 x 4 lattice"):
        init_encoder(EncoderConfig(stage1_nodes=64), torch.Generator().manual_seed(0), stage1_state=small)
