"""Senses, vision: the two foveal windows of the paper, cut from the rendered 110x110 centre window.

fine   = central 55x55 of the 110x110 window (11 deg at f = 285.6 px)
coarse = the 110x110 window reduced 2x by one Gaussian-pyramid step (22 deg, 0.4 deg/px)
"""

from __future__ import annotations

import functools

import numpy as np

CENTRE_WINDOW_PX = 110  # the centre of the eye image that the world renders; the coarse fovea is it reduced 2x
FOVEA_PX = 55  # both foveae, and the encoder's input window
_FINE_START = (CENTRE_WINDOW_PX - FOVEA_PX) // 2  # 27: the 55x55 window sits at [27:82]
_BINOMIAL5 = np.array([1.0, 4.0, 6.0, 4.0, 1.0], dtype=np.float32) / 16.0


def fine_window(window: np.ndarray) -> np.ndarray:
    """Central 55x55 crop.

    Args:
        window: (..., 110, 110) float32 grey image in [0, 1].

    Returns:
        (..., 55, 55) view of the centre.
    """
    s = _FINE_START
    return window[..., s : s + FOVEA_PX, s : s + FOVEA_PX]


def pyramid_reduce(image: np.ndarray) -> np.ndarray:
    """One Gaussian-pyramid reduce step (5-tap binomial blur, then keep every second pixel).

    Edges are reflected, as in the AEC code's ``impyramid(..., 'reduce')`` (docs/model.md §1); the blur
    removes the energy above the new Nyquist frequency so the 2x subsampling does not alias.

    The blur, the subsampling and the reflected edges are linear in the image, so they are one (H/2 x H) matrix on
    the left and one (W x W/2) on the right: two small products instead of a padded copy and twenty strided
    multiply-adds (a third of the time, within 1 float32 ulp of them; docs/speed.md, "Stop 42").

    Args:
        image: (..., H, W) float32, H and W even.

    Returns:
        (..., H/2, W/2) float32.
    """
    h, w = image.shape[-2:]
    return (_reduce_matrix(h) @ np.asarray(image, np.float32) @ _reduce_matrix(w).T).astype(np.float32, copy=False)


@functools.lru_cache(maxsize=8)
def _reduce_matrix(n: int) -> np.ndarray:
    """(n/2, n) float32: row o holds the binomial taps at 2o-2 .. 2o+2, folded back at the edges ("reflect": -1 is 1,
    n is n-2), so that M @ x is the blurred, subsampled x along that axis."""
    if n % 2 or n < 3:
        raise ValueError(f"pyramid_reduce needs an even size of at least 4 pixels, got {n}")
    matrix = np.zeros((n // 2, n), np.float64)
    for out in range(n // 2):
        for tap, weight in enumerate(_BINOMIAL5.astype(np.float64)):
            j = abs(2 * out + tap - 2)  # reflect at the start
            matrix[out, j if j < n else 2 * (n - 1) - j] += weight  # and at the end
    matrix = matrix.astype(np.float32)
    matrix.setflags(write=False)  # cached and shared: read-only
    return matrix


def coarse_window(window: np.ndarray) -> np.ndarray:
    """The 110x110 window reduced to 55x55 (see :func:`pyramid_reduce`)."""
    return pyramid_reduce(window)
