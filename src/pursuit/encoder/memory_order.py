"""Memory order of the encoder's state tensors (encoder layer): joining trials without losing it.

The hot paths read some state tensors as GEMM operands on a view of a permuted layout: the bases transposed
(:class:`pursuit.encoder.gassom.GassomState`), the predictor's hidden weights in (S,I,N,H) order
(:func:`pursuit.encoder.predictor.hidden_weights_layout`). ``torch.cat`` returns the plain order, so a state joined
with it made every step copy those tensors back first (600 kB for the hidden weights, every forward pass of a
training run: docs/speed.md, "Stop 41").
"""

from __future__ import annotations

import torch
from torch import Tensor


def cat_in_memory_order(values: list[Tensor], axis: int) -> Tensor:
    """``torch.cat(values, axis)``, held in the first value's memory order (the plain order where that is not a
    permutation of a dense tensor)."""
    v = values[0]
    order = sorted(range(v.dim()), key=lambda d: -v.stride(d))  # the axes from outermost to innermost in memory
    if order == list(range(v.dim())) or not v.permute(order).is_contiguous():
        return torch.cat(values, dim=axis)
    joined = torch.cat([x.permute(order) for x in values], dim=order.index(axis))
    return joined.permute([order.index(d) for d in range(v.dim())])


__all__ = ["cat_in_memory_order"]
