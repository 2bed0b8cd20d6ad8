"""Stage 2 on the PCA-reduced whitened input (``stage2.pca_dim``): at k = D it is the full form in rotated
coordinates; at k < D its input is the symmetric whitening's output on the top-k principal directions."""

import pytest
import torch

from pursuit.config import ConfigError
from pursuit.encoder import gassom as gs
from pursuit.encoder import stage2 as s2
from pursuit.encoder import whitening as wh
from pursuit.encoder.diagnostics import mean_overlap

D, R, P = 12, 10, 6  # stage-2 dimension, raw input dimension, patch streams
BASE = dict(n_nodes=4, warmup_it=1, burnin_it=4, belief_reset_it=0, sigma_h0=1.0)


def _inputs(n: int, seed: int = 3) -> list[torch.Tensor]:
    """Raw inputs r (1,2,P,R) with unequal variances along R, so that the principal directions are distinct."""
    g = torch.Generator().manual_seed(seed)
    scale = torch.linspace(2.0, 0.2, R)
    return [torch.randn(1, 2, P, R, generator=g) * scale for _ in range(n)]


def _state(cfg: s2.Stage2Config) -> s2.Stage2State:
    g = torch.Generator().manual_seed(5)
    a_map = torch.randn(2, R, D, generator=g)
    return s2.init_stage2(cfg, 2, D, 1, g, n_patches=P, in_map=a_map)


def _run(cfg: s2.Stage2Config, inputs: list[torch.Tensor]) -> tuple[list[torch.Tensor], s2.Stage2State]:
    st, energies = _state(cfg), []
    for r in inputs:
        out, st = s2.stage2_step(cfg, st, r)
        energies.append(out.energy)
    return energies, st


def test_at_the_full_dimension_it_is_the_full_form_rotated():
    """k = D keeps every direction: the energies, posteriors and (lifted) bases equal the full form's to float32
    round-off through the burn-in and 20 learning steps (the GASSOM step is equivariant under rotations)."""
    inputs = _inputs(26)
    full_e, full = _run(s2.Stage2Config(**BASE), inputs)
    pca_e, pca = _run(s2.Stage2Config(**BASE, pca_dim=D), inputs)
    for a, b in zip(full_e, pca_e, strict=True):
        assert torch.allclose(a, b, atol=2e-4)
    assert pca.gassom.bases.shape == full.gassom.bases.shape and pca.lift.shape == (2, D, D)
    lifted = torch.einsum("sdr,smrk->smdk", pca.lift, pca.gassom.bases)
    assert torch.allclose(lifted @ lifted.transpose(-1, -2), full.gassom.bases @ full.gassom.bases.transpose(-1, -2),
                          atol=1e-3)  # the same subspaces (a basis within a node's plane is not unique)
    assert full.lift.numel() == 0


def _burnin_sums(cfg: s2.Stage2Config, inputs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """The burn-in's sums Σ y yᵀ (S,D,D) and counts (S,), recomputed from its inputs (the state drops them once the
    whitener is made): the steps after the warm-up's, y = normalise(r·A) centred, every stream kept."""
    st = _state(cfg)
    steps = inputs[cfg.warmup_it:cfg.warmup_it + cfg.burnin_it]
    y = torch.cat([s2.prepare_input(st, r, whitened=False, center=cfg.center) for r in steps], dim=2)
    y = y.transpose(0, 1).flatten(1, 2).double()  # (S, steps·P, D)
    return y.transpose(1, 2) @ y, torch.full((y.shape[0],), y.shape[1])


def test_below_the_full_dimension_the_input_is_the_whitened_input_on_the_top_directions():
    k = 5
    cfg = s2.Stage2Config(**BASE, pca_dim=k)
    inputs = _inputs(7)
    _, st = _run(cfg, inputs)
    cov, count = _burnin_sums(cfg, inputs)
    assert st.cov.numel() == 0 and st.cov_count.tolist() == count.tolist()
    assert s2.phase(cfg, st) == "learn"
    assert st.whitener.shape == (2, R, k) and st.gassom.bases.shape == (2, 4, k, 2) and st.lift.shape == (2, D, k)
    assert torch.allclose(st.lift.transpose(-1, -2) @ st.lift, torch.eye(k).expand(2, k, k), atol=1e-5)
    r = _inputs(1, seed=9)[0]
    w_full, top = wh.whitening_matrix(cov, count, cfg.whiten_eps)[0], st.lift
    ref = gs.normalise(r @ st.in_map[None]) @ w_full[None]  # the full form's W·y (W symmetric)
    ref = ref @ top @ top.transpose(-1, -2)  # projected on the top-k directions
    ref = ref / ref.norm(dim=-1, keepdim=True)
    z = s2.prepare_input(st, r, whitened=True)  # (1,2,P,k)
    assert torch.allclose(z @ top.transpose(-1, -2)[None], ref, atol=1e-4)
    # the eigenvalues come largest first: the first coordinate carries the most of the burn-in's variance
    lam = torch.linalg.eigvalsh(cov / count[:, None, None])
    assert torch.allclose((top.double().transpose(-1, -2) @ cov @ top.double()).diagonal(dim1=-2, dim2=-1)
                          / count[:, None], lam.flip(-1)[:, :k], rtol=1e-3)


def test_it_learns_in_k_dimensions_and_keeps_orthonormal_bases():
    cfg = s2.Stage2Config(**BASE, pca_dim=4)
    _, st = _run(cfg, _inputs(40))
    b = st.gassom.bases
    assert b.shape == (2, 4, 4, 2) and st.gassom.step.tolist() == [35, 35]
    assert torch.allclose(b.transpose(-1, -2) @ b, torch.eye(2).expand(2, 4, 2, 2), atol=1e-4)
    assert torch.isfinite(mean_overlap(b)).all()


def test_bad_settings_are_named():
    with pytest.raises(ConfigError, match="pca_dim > 0 needs stage2.whiten"):
        s2.Stage2Config(pca_dim=8, whiten=False)
    with pytest.raises(ConfigError, match="0 \\(off\\) or >= 2"):
        s2.Stage2Config(pca_dim=1)
    with pytest.raises(ConfigError, match="pca_dim = 13 exceeds stage 2's input dimension 12"):
        _state(s2.Stage2Config(**BASE, pca_dim=13))
