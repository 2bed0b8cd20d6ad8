import torch

from pursuit.encoder.reductions import argmax_last


def test_argmax_last_is_torchs_argmax_with_ties_nan_strides_and_keepdim():
    g = torch.Generator().manual_seed(0)
    for shape in ((2, 100, 256), (1, 2, 100, 256), (7,), (3, 1)):
        x = torch.randint(0, 4, shape, generator=g).to(torch.float32)  # few values: ties in most rows
        for t in (x, x.double(), x.transpose(0, -1) if x.dim() > 1 else x, -x):
            for keepdim in (False, True):
                got, want = argmax_last(t, keepdim=keepdim), t.argmax(-1, keepdim=keepdim)
                assert got.dtype == torch.int64 and torch.equal(got, want)
    x = torch.tensor([[1.0, float("nan"), 3.0, float("nan")], [2.0, 2.0, 1.0, 0.0]])
    assert torch.equal(argmax_last(x), x.argmax(-1))  # the first NaN counts as the maximum, as in torch


def test_argmax_last_leaves_other_tensors_to_torch():
    x = torch.rand(3, 5, requires_grad=True)
    assert torch.equal(argmax_last(x), x.argmax(-1))
    ints = torch.randint(0, 9, (4, 6))
    assert torch.equal(argmax_last(ints), ints.argmax(-1))
    assert torch.equal(argmax_last(torch.tensor([0.5, 2.0, 2.0])), torch.tensor(1))  # 1-d: a 0-d index, as torch
