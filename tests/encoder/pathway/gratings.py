"""Synthetic stimuli for the encoder tests: Gabor quadrature stage-1 bases and drifting gratings."""

import math

import torch

from pursuit.encoder import gassom as gs
from pursuit.encoder import geometry


def gabor_stage1(n_nodes: int, gen: torch.Generator, n_scales: int = 2) -> gs.GassomState:
    """A hand-made stage 1: random Gabor quadrature pairs on 10x10 patches (docs/tuning.md §2 'Gabor init')."""
    yy, xx = torch.meshgrid(torch.arange(10.0), torch.arange(10.0), indexing="ij")
    shape = (n_scales, n_nodes)
    theta = torch.rand(shape, generator=gen) * math.pi
    freq = 0.08 + 0.17 * torch.rand(shape, generator=gen)
    cy, cx = 2 + 5 * torch.rand(shape, generator=gen), 2 + 5 * torch.rand(shape, generator=gen)
    d = (xx - cx[..., None, None]) * torch.cos(theta)[..., None, None] + (yy - cy[..., None, None]) * torch.sin(
        theta)[..., None, None]
    env = torch.exp(-((xx - cx[..., None, None]) ** 2 + (yy - cy[..., None, None]) ** 2) / (2 * 2.5**2))
    arg = 2 * math.pi * freq[..., None, None] * d
    pair = torch.stack([env * torch.cos(arg), env * torch.sin(arg)], -1).flatten(2, 3)  # (S,N,100,2)
    pair = pair - pair.mean(2, keepdim=True)
    st = gs.init_state(gs.GassomConfig(n_nodes=n_nodes, dim=100), n_scales, gen)
    return gs.GassomState(bases=geometry.orthonormalise(pair), trans=st.trans, trans_stats=st.trans_stats,
                          step=st.step)


def grating_windows(batch: int, gen: torch.Generator, n_frames: int = 2) -> torch.Tensor:
    """(T, B, 2, 55, 55) drifting cosine gratings: random orientation, wavelength 3-20 px, speed -2..2 px/frame."""
    yy, xx = torch.meshgrid(torch.arange(55.0), torch.arange(55.0), indexing="ij")
    theta = torch.rand(batch, 2, generator=gen) * math.pi
    lam = 3 + 17 * torch.rand(batch, 2, generator=gen)
    speed = 4 * torch.rand(batch, 2, generator=gen) - 2
    phase = 2 * math.pi * torch.rand(batch, 2, generator=gen)
    d = xx * torch.cos(theta)[..., None, None] + yy * torch.sin(theta)[..., None, None]
    t = torch.arange(n_frames, dtype=torch.float32)[:, None, None, None, None]
    return torch.cos(2 * math.pi * (d - speed[..., None, None] * t) / lam[..., None, None] + phase[..., None, None])
