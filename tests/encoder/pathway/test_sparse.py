"""Sparse-coding pathway (docs/model.md §7.2): matching pursuit and the online dictionary step."""

import torch

from pursuit.encoder import sparse as sc
from pursuit.encoder.patches import extract_patches


def test_reconstruction_error_decreases_with_atoms():
    g = torch.Generator().manual_seed(0)
    cfg = sc.SparseConfig()
    st = sc.init_sparse(cfg, 2, 200, g)
    w0, w1 = torch.rand(2, 2, 55, 55, generator=g).unbind(0)
    z = sc.patch_pairs(extract_patches(w1[None]), extract_patches(w0[None]))  # (1,2,100,200)
    zs = z.transpose(0, 1).flatten(1, 2)
    errs = []
    for k in range(1, 11):
        a = sc.matching_pursuit(st.dictionary, zs, k)
        errs.append((zs - a @ st.dictionary.transpose(1, 2)).square().sum(-1).mean().item())
    assert all(e1 < e0 for e0, e1 in zip(errs, errs[1:])), errs
    assert errs[-1] < errs[0] < 2.0


def _matching_pursuit_as_first_written(dictionary, x, n_active):
    """The form that :func:`sc.matching_pursuit` replaced (element-wise gathers, a new ``a`` per step)."""
    c = x @ dictionary
    gram = dictionary.transpose(1, 2) @ dictionary
    a = torch.zeros_like(c)
    for _ in range(n_active):
        j = c.abs().argmax(-1, keepdim=True)
        cj = c.gather(-1, j)
        a = a.scatter_add(-1, j, cj)
        c = c - cj * torch.gather(gram, 1, j.expand(-1, -1, gram.shape[-1]))
    return a


def test_matching_pursuit_equals_its_first_form_bit_for_bit_also_when_an_atom_is_picked_twice():
    g = torch.Generator().manual_seed(3)
    for n_atoms, n_active in ((256, 10), (8, 12)):  # 12 picks of 8 atoms: repeats are certain
        d = torch.rand(2, 200, n_atoms, generator=g) - 0.5
        d = d / d.norm(dim=1, keepdim=True)
        x = torch.randn(2, 37, 200, generator=g)
        first = _matching_pursuit_as_first_written(d, x, n_active)
        assert torch.equal(sc.matching_pursuit(d, x, n_active), first)  # on a CPU: the NumPy steps
        c, gram = x @ d, d.transpose(1, 2) @ d
        picks, coefs = sc._pursuit_steps(c, gram, n_active)  # the torch steps (any other device)
        assert torch.equal(torch.zeros_like(c).scatter_add_(-1, picks, coefs), first)


def test_step_shapes_unit_columns_and_learning():
    g = torch.Generator().manual_seed(1)
    cfg = sc.SparseConfig(n_atoms=32, lr=0.2)
    st = sc.init_sparse(cfg, 2, 200, g)
    z = sc.patch_pairs(extract_patches(torch.rand(3, 2, 55, 55, generator=g)),
                       extract_patches(torch.rand(3, 2, 55, 55, generator=g)))
    first = None
    for _ in range(30):
        out, st = sc.sparse_step(cfg, st, z)
        err = out.residual.square().sum(-1).mean().item()
        first = err if first is None else first
    assert out.features.shape == (3, 64) and (out.features >= 0).all()
    assert torch.allclose(st.dictionary.norm(dim=1), torch.ones(2, 32), atol=1e-5)
    assert err < first  # the dictionary adapts to the repeated inputs
    assert (sc.recon_reward(z, out.residual) <= 0).all()


def test_every_sample_learning_takes_the_fused_step_equal_to_the_weighted_one():
    """With no mask (or all streams learning) the step is one fused product-add with the weight 1/(B·P) folded in;
    it equals the weighted step that a mask takes, to float32 round-off, and a mask that drops one trial's samples
    moves the dictionary as the kept trial's samples alone do."""
    g = torch.Generator().manual_seed(4)
    cfg = sc.SparseConfig()
    st = sc.init_sparse(cfg, 2, 200, g)
    z = sc.patch_pairs(extract_patches(torch.rand(2, 2, 55, 55, generator=g)),
                       extract_patches(torch.rand(2, 2, 55, 55, generator=g)))
    fused = sc.sparse_step(cfg, st, z)[1].dictionary
    assert torch.equal(sc.sparse_step(cfg, st, z, torch.tensor([True, True]))[1].dictionary, fused)
    out = sc.sparse_step(cfg, st, z)[0]
    r, a = out.residual.transpose(0, 1).flatten(1, 2), out.coef.transpose(0, 1).flatten(1, 2)
    weighted = st.dictionary + cfg.lr * (r / r.shape[1]).transpose(1, 2) @ a
    weighted = weighted / weighted.norm(dim=1, keepdim=True)
    assert torch.allclose(fused, weighted, atol=1e-6) and not torch.equal(fused, st.dictionary)
    kept = sc.sparse_step(cfg, st, z, torch.tensor([True, False]))[1].dictionary
    assert torch.allclose(kept, sc.sparse_step(cfg, st, z[:1])[1].dictionary, atol=1e-6)
