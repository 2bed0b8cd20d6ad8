"""World, texture filtering: low-pass a plane's texture for the distance it is seen at, so that the renderer's
nearest-texel sampling does not alias (docs/world.md).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from PIL import Image
from scipy import ndimage


def texels_per_pixel(plane_width_m: float, distance_m: float, focal_px: float, texture_width_texels: int) -> float:
    """Texels per camera pixel where the plane is nearest and seen head-on (its centre, straight ahead).

    One pixel spans ``distance_m / focal_px`` metres there. Off-axis and oblique views see more texels per pixel
    (about 1/cos² of the angle), so pass ``distance_m / cos(angle)**2`` for a worst case.
    """
    if min(plane_width_m, distance_m, focal_px, texture_width_texels) <= 0:
        raise ValueError("plane width, distance, focal length and texture width must be positive")
    return texture_width_texels * distance_m / (focal_px * plane_width_m)


def prefilter(
    texture: np.ndarray, texels_per_px: float, mode: Literal["downsample", "blur"] = "downsample"
) -> tuple[np.ndarray, float]:
    """Low-pass ``texture`` so that sampling it every ``texels_per_px`` texels (nearest neighbour) does not alias.

    ``downsample`` resizes by 1/ratio with Pillow's Lanczos filter (antialiased, 3 lobes), so the renderer then
    samples about one texel per pixel; texture coordinates must be normalised (0..1) for this to be transparent.
    ``blur`` keeps the size and applies a Gaussian of sigma = 0.7 x ratio texels: amplitude 0.09 at the sampling
    Nyquist frequency 1/(2 ratio) cycles/texel, and about 1 % of a white texture's power left above it.

    Args:
        texture: (H, W) float32.
        texels_per_px: ratio from :func:`texels_per_pixel`; at <= 1 the texture is returned unchanged.
        mode: see above.

    Returns:
        (filtered texture float32, texels per pixel of the returned texture).
    """
    if texels_per_px <= 1.0:
        return texture, texels_per_px
    if mode == "blur":
        out = ndimage.gaussian_filter(np.asarray(texture, dtype=np.float32), sigma=0.7 * texels_per_px, mode="reflect")
        return out.astype(np.float32), texels_per_px
    h, w = texture.shape
    new_w, new_h = max(1, round(w / texels_per_px)), max(1, round(h / texels_per_px))
    img = Image.fromarray(np.ascontiguousarray(texture, dtype=np.float32), mode="F")
    return np.asarray(img.resize((new_w, new_h), Image.LANCZOS), dtype=np.float32), texels_per_px * new_w / w


def prefilter_for_view(
    texture: np.ndarray, plane_width_m: float, distance_m: float, focal_px: float,
    mode: Literal["downsample", "blur"] = "downsample",
) -> tuple[np.ndarray, float]:
    """:func:`prefilter` at the ratio :func:`texels_per_pixel` gives for this plane, distance and camera."""
    ratio = texels_per_pixel(plane_width_m, distance_m, focal_px, texture.shape[1])
    return prefilter(texture, ratio, mode)
