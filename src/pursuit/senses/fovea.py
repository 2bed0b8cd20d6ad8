"""Senses, vision: the two foveal windows of the paper, cut from the rendered 110x110 centre window.

fine   = central 55x55 of the 110x110 window (11 deg at f = 285.6 px)
coarse = the 110x110 window reduced 2x by one Gaussian-pyramid step (22 deg, 0.4 deg/px)
"""

from __future__ import annotations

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

    Args:
        image: (..., H, W) float32, H and W even.

    Returns:
        (..., H/2, W/2) float32.
    """
    pad = [(0, 0)] * (image.ndim - 2) + [(2, 2), (2, 2)]
    padded = np.pad(image, pad, mode="reflect")
    k = _BINOMIAL5
    # separable blur, evaluated only at the kept rows/columns (half the work of a full blur)
    rows = sum(k[i] * padded[..., i : i + image.shape[-2] : 2, :] for i in range(5))
    return sum(k[i] * rows[..., :, i : i + image.shape[-1] : 2] for i in range(5)).astype(np.float32)


def coarse_window(window: np.ndarray) -> np.ndarray:
    """The 110x110 window reduced to 55x55 (see :func:`pyramid_reduce`)."""
    return pyramid_reduce(window)
