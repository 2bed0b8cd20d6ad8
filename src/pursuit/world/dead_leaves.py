"""World, procedural textures: exact dead-leaves images (Matheron 1968; Lee, Mumford & Huang 2001; docs/world.md §7.5):
opaque disks with radius pdf ∝ r^-3 and grey levels ~ U(0, 1), drawn front to back until every pixel is covered.
They have edges, occlusions and a roughly 1/f amplitude spectrum, which Gaussian 1/f noise lacks."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def leaf_radii(rng: np.random.Generator, n: int, r_min: float, r_max: float) -> np.ndarray:
    """(n,) radii with pdf ∝ r^-3 on [r_min, r_max] (inverse CDF), texels."""
    lo, hi = r_min**-2, r_max**-2
    return (lo - rng.random(n) * (lo - hi)) ** -0.5


_FREE = np.iinfo(np.int64).max  # owner id of a pixel no disk covers yet
_PAIRS_PER_CALL = 2_000_000  # bounds the (disk, pixel) pair arrays to about 100 MB


def _raster_disks(disks: np.ndarray, owner: np.ndarray, width: int, height: int) -> None:
    """Give each still-free pixel the id of the front-most disk covering it (in place).

    Args:
        disks: (K, 4) rows [cx, cy, r, id], ids increasing from front to back.
        owner: (H*W,) int64 disk id per pixel; ``_FREE`` where no disk has been placed yet.
    """
    cx, cy, r = disks[:, 0], disks[:, 1], disks[:, 2]
    x0 = np.clip(np.floor(cx - r), 0, width).astype(np.int64)
    x1 = np.clip(np.floor(cx + r) + 1, 0, width).astype(np.int64)
    y0 = np.clip(np.floor(cy - r), 0, height).astype(np.int64)
    y1 = np.clip(np.floor(cy + r) + 1, 0, height).astype(np.int64)
    w, h = x1 - x0, y1 - y0
    n = np.where((w > 0) & (h > 0), w * h, 0)
    if n.sum() == 0:
        return
    d = np.repeat(np.arange(len(r)), n)  # one row per (disk, bounding-box pixel) pair
    off = np.arange(d.size) - (np.cumsum(n) - n)[d]
    x, y = x0[d] + off % w[d], y0[d] + off // w[d]
    hit = (x + 0.5 - cx[d]) ** 2 + (y + 0.5 - cy[d]) ** 2 <= r[d] ** 2
    pix, d = y[hit] * width + x[hit], d[hit]
    free = owner[pix] == _FREE
    np.minimum.at(owner, pix[free], disks[d[free], 3].astype(np.int64))




def _keep_near_free(disks: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Drop disks that cannot reach any free pixel; ``dist`` (H, W) is a (possibly stale, so smaller) distance to
    the nearest free pixel. Dropping them is exact: they would paint nothing."""
    h, w = dist.shape
    ccx, ccy = np.clip(disks[:, 0], 0, w - 1), np.clip(disks[:, 1], 0, h - 1)
    lower = dist[ccy.astype(int), ccx.astype(int)] - np.hypot(disks[:, 0] - ccx, disks[:, 1] - ccy)
    return disks[lower <= disks[:, 2] + 1.5]


def dead_leaves(rng: np.random.Generator, width: int, height: int, r_min: float, r_max: float) -> np.ndarray:
    """Exact dead-leaves image: disks are drawn front to back until every pixel is covered.

    Vectorised: disks come in batches and are rasterised as (disk, pixel) pairs; once most pixels are covered,
    a distance transform of the free pixels discards the (many) disks that would land on covered ground only.

    Returns:
        (height, width) float32 grey levels in [0, 1].
    """
    owner = np.full(width * height, _FREE, dtype=np.int64)
    margin, grey, n_drawn, dist, n_free_at_dist = r_max, [], 0, None, 0
    while (n_free := int(np.count_nonzero(owner == _FREE))) > 0:
        late = n_free < 0.3 * owner.size
        k = 200_000 if late else 20_000  # late batches are mostly discarded, so make them large
        disks = np.column_stack([
            rng.uniform(-margin, width + margin, k), rng.uniform(-margin, height + margin, k),
            leaf_radii(rng, k, r_min, r_max), np.arange(n_drawn, n_drawn + k),
        ])
        grey.append(rng.random(k))
        n_drawn += k
        if late:
            if dist is None or n_free < 0.25 * n_free_at_dist:
                dist, n_free_at_dist = ndimage.distance_transform_edt(owner.reshape(height, width) != _FREE), n_free
            disks = _keep_near_free(disks, dist)
        cum = np.cumsum((2 * disks[:, 2] + 2) ** 2)  # bounding-box pixels, an upper bound of the pairs
        cuts = list(np.searchsorted(cum, np.arange(_PAIRS_PER_CALL, cum[-1], _PAIRS_PER_CALL))) if len(cum) else []
        for lo, hi in zip([0, *cuts], [*cuts, len(disks)]):
            if hi > lo:  # sub-batches in id order, so front disks are always placed first
                _raster_disks(disks[lo:hi], owner, width, height)
    return np.concatenate(grey)[owner].reshape(height, width).astype(np.float32)


