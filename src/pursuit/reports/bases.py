"""Reports: the stage-1 basis figure (paper Fig. 4A,B) from a saved GassomState (no training here).

One basis vector of each node's pair, as a sqrt(N) × sqrt(N) array of patch images laid out on the GASSOM
lattice (node n at row n // side, column n % side), one panel per scale.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pursuit.encoder.gassom import GassomState


def basis_mosaic(bases: np.ndarray, column: int = 0, gap_px: int = 1) -> np.ndarray:
    """Tile one column of every node's basis into a lattice image.

    Args:
        bases: (N,D,K) one scale's bases, D = patch², vectors row-major (y, x).
        column: which of the K vectors to show.
        gap_px: blank pixels between tiles.

    Returns:
        (side·(p+gap)+gap,)² float image in [−1, 1]; each tile scaled by its own max |value|, gaps NaN.
    """
    n, d, _ = bases.shape
    side, p = math.isqrt(n), math.isqrt(d)
    step = p + gap_px
    tiles = bases[:, :, column].reshape(n, p, p)
    tiles = tiles / np.maximum(np.abs(tiles).max(axis=(1, 2), keepdims=True), 1e-12)
    padded = np.full((n, step, step), np.nan)
    padded[:, gap_px:, gap_px:] = tiles  # gap above and left of every tile
    mosaic = padded.reshape(side, side, step, step).transpose(0, 2, 1, 3).reshape(side * step, side * step)
    return np.pad(mosaic, ((0, gap_px), (0, gap_px)), constant_values=np.nan)


def plot_bases(
    state: GassomState, out_png: str | Path, titles: tuple[str, ...] = ("A  fine", "B  coarse")
) -> list[Path]:
    """Write the Fig. 4A,B-style figure as PNG and PDF next to each other.

    Args:
        state: GassomState with bases (S,N,D,K).
        out_png: path of the PNG; the PDF gets the same stem.
        titles: one panel title per scale.

    Returns:
        [png_path, pdf_path].
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bases = state.bases.detach().cpu().numpy()
    s = bases.shape[0]
    fig, axes = plt.subplots(1, s, figsize=(4.2 * s, 4.4), squeeze=False)
    cmap = plt.get_cmap("gray").with_extremes(bad="white")
    for i, ax in enumerate(axes[0]):
        ax.imshow(basis_mosaic(bases[i]), cmap=cmap, vmin=-1, vmax=1, interpolation="nearest")
        ax.set_title(titles[i] if i < len(titles) else f"scale {i}", loc="left")
        ax.set_axis_off()
    fig.tight_layout()
    png = Path(out_png)
    pdf = png.with_suffix(".pdf")
    fig.savefig(png, dpi=150)
    fig.savefig(pdf)
    plt.close(fig)
    return [png, pdf]


__all__ = ["basis_mosaic", "plot_bases"]
