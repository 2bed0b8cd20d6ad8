"""Encoder input: foveal windows -> normalised 10x10 patches (docs/model.md §1-§2), the first step of the visual pathway.

Patch order is fixed everywhere: patch index ``i = 10*a + b`` for the top-left corner ``(5a, 5b)`` (row ``a``,
column ``b``), and pixels inside a patch are flattened row-major (``d = 10*row + col``), which is what
``torch.nn.functional.unfold`` produces.
"""

from __future__ import annotations

from torch import Tensor

from pursuit.senses.fovea import FOVEA_PX

PATCH_PX = 10
STRIDE_PX = 5
N_PATCHES = ((FOVEA_PX - PATCH_PX) // STRIDE_PX + 1) ** 2  # 100
PATCH_DIM = PATCH_PX * PATCH_PX  # 100

# eps of the unit-norm step: real texture patches have norms >> 1e-4 (pixel values O(0.1-1)), while the float32
# round-off of a constant patch after mean removal is ~1e-6, so a blank patch stays ~0 instead of becoming noise.
NORM_EPS = 1e-4

def normalise_patches(x: Tensor, eps: float = NORM_EPS) -> Tensor:
    """Zero-mean, unit-norm rows (docs/model.md §2): ``x <- x - mean(x); x <- x / max(||x||, eps)``.

    Args:
        x: (..., D) float32 raw patches.
        eps: norm floor; patches with a smaller norm keep their (tiny) size, so blank patches stay ~0.

    Returns:
        (..., D) float32 normalised patches.
    """
    x = x - x.mean(dim=-1, keepdim=True)
    x = x - x.mean(dim=-1, keepdim=True)  # second pass removes the round-off of the first mean (blank patches -> 0)
    return x / x.norm(dim=-1, keepdim=True).clamp_min(eps)


def extract_patches(windows: Tensor, eps: float = NORM_EPS) -> Tensor:
    """Cut each 55x55 window into 100 overlapping 10x10 patches (stride 5) and normalise them (docs/model.md §2).

    Args:
        windows: (B, S, 55, 55) float32 foveal windows (S scales: fine, coarse), any intensity units.
        eps: norm floor of :func:`normalise_patches`.

    Returns:
        (B, S, P=100, D=100) float32 patches x_{1,s,i}(t), zero-mean and unit-norm (norm ~0 for blank patches).
    """
    return normalise_patches(cut_patches(windows), eps)


def cut_patches(windows: Tensor) -> Tensor:
    """The raw patches (B, S, P=100, D=100) of (B, S, 55, 55) windows, in the order of ``F.unfold`` transposed.

    A strided view (patch row a, patch column b, pixel row, pixel column) copied once: ``unfold`` copies twice (its
    (D, P) columns, then their transpose), 5x the time of the one copy at the paper's size (docs/speed.md, "Stop 41")."""
    if windows.dim() != 4 or windows.shape[-2:] != (FOVEA_PX, FOVEA_PX):
        raise ValueError(f"windows must be (B,S,{FOVEA_PX},{FOVEA_PX}), got {tuple(windows.shape)}")
    w = windows.contiguous()
    row, col = w.stride(-2), w.stride(-1)
    n = (FOVEA_PX - PATCH_PX) // STRIDE_PX + 1
    view = w.as_strided((*w.shape[:2], n, n, PATCH_PX, PATCH_PX),
                        (*w.stride()[:2], STRIDE_PX * row, STRIDE_PX * col, row, col))
    return view.reshape(*w.shape[:2], N_PATCHES, PATCH_DIM)


__all__ = ["N_PATCHES", "PATCH_DIM", "cut_patches", "extract_patches", "normalise_patches"]
