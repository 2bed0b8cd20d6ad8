"""Reductions the encoder's hot paths take many times per step (encoder layer).

torch's last-axis ``argmax`` kernel on a CPU runs at a few ns per element: on the (2, 100, 256) correlations of the
matching pursuit it takes about 120 µs against NumPy's 20 µs and ``amax``'s 13 µs (one thread; docs/speed.md,
"The non-GEMM work of a training iteration"). The pursuit takes ten per step, the GASSOM neighbourhood and the
stage-2 diagnostics three more.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def numpy_can_take(x: Tensor) -> bool:
    """Whether the NumPy forms of the hot paths may run on ``x``'s memory: a float CPU tensor without autograd."""
    return x.device.type == "cpu" and not x.requires_grad and x.dtype in (torch.float32, torch.float64)


def pair_sum(z: Tensor) -> Tensor:
    """z[..., 0] + z[..., 1]: (..., 2) -> (...), the sum over a trailing pair axis.

    A reduction over a trailing axis of size 2 is a slow strided kernel on a CPU, and a product of two strided
    halves runs it twice: square or multiply the contiguous tensor first, then add its halves once (the same
    rounding as the component form, docs/speed.md, "Stop 41")."""
    return z[..., 0] + z[..., 1]


def argmax_last(x: Tensor, keepdim: bool = False) -> Tensor:
    """``x.argmax(-1, keepdim)``, equal to it (the first maximum's index, a NaN counting as the maximum), int64.

    On a CPU tensor without autograd it runs through NumPy's ``argmax`` (6x faster at the encoder's shapes); on
    any other device it is torch's own."""
    if x.dim() == 0 or not numpy_can_take(x):
        return x.argmax(-1, keepdim=keepdim)
    idx = torch.from_numpy(np.asarray(x.numpy().argmax(-1)))  # asarray: a 1-d input gives a NumPy scalar
    return idx.unsqueeze(-1) if keepdim else idx
