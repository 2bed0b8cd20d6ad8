"""Reports, scene views (``pursuit render``): the right-eye image with the fovea windows outlined, the two
windows, a third-person view, and the hand coverage of each window, at the home pose and a few babbling poses."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from pursuit.rng import numpy_stream
from pursuit.senses.fovea import CENTRE_WINDOW_PX, FOVEA_PX, coarse_window, fine_window
from pursuit.world.scene import World, WorldConfig
from pursuit.world.trajectory import draw_via


def _outline(image: np.ndarray) -> Image.Image:
    """The 320x240 view with the 110x110 (green) and 55x55 (red) windows drawn on it."""
    img = Image.fromarray(image)
    draw = ImageDraw.Draw(img)
    h, w = image.shape[:2]
    for size, colour in ((CENTRE_WINDOW_PX, (0, 255, 0)), (FOVEA_PX, (255, 0, 0))):
        x0, y0 = (w - size) // 2, (h - size) // 2
        draw.rectangle([x0, y0, x0 + size - 1, y0 + size - 1], outline=colour)
    return img


def _grey_png(window: np.ndarray, path: Path, scale: int = 4) -> None:
    img = Image.fromarray((np.clip(window, 0, 1) * 255).astype(np.uint8))
    img.resize((img.width * scale, img.height * scale), Image.NEAREST).save(path)


def hand_coverage(world: World) -> dict[str, float]:
    """Fraction of robot pixels in the 55x55 and 110x110 windows at the world's current pose."""
    mask = world.renderer.hand_mask_window()
    return {"fine_55": float(fine_window(mask).mean()), "window_110": float(mask.mean())}


def poses(cfg: WorldConfig, n_babble: int, seed: int) -> dict[str, np.ndarray]:
    """Home plus ``n_babble`` random babbling via points (deg)."""
    out = {"home": np.asarray(cfg.babble.home_deg, float)}
    for i, q in enumerate(draw_via(cfg.babble, numpy_stream(seed, "render.poses"), n_babble)):
        out[f"babble{i}"] = q
    return out


def render_views(out_dir: str | Path, backend: str, n_babble: int = 3, seed: int = 0,
                 cfg: WorldConfig | None = None) -> dict[str, dict]:
    """Write the PNGs for every pose and return the hand coverage per pose.

    Files per pose: ``{pose}_{backend}_eye.png`` (320x240, windows outlined), ``_fine.png``, ``_coarse.png``,
    ``_third_person.png``. ``cfg`` is the world to show (default: the default world); ``backend`` overrides its
    renderer.
    """
    out = Path(out_dir)
    cfg = WorldConfig() if cfg is None else cfg
    cfg = replace(cfg, render=replace(cfg.render, backend=backend))
    out.mkdir(parents=True, exist_ok=True)
    world = World(cfg, seed=seed)
    name = type(world.renderer).__name__.replace("Renderer", "").lower()
    report = {}
    try:
        world.start_test(np.asarray(cfg.babble.home_deg, float)[None], world.texture_index, 0.6)
        for pose_name, q in poses(cfg, n_babble, seed).items():
            world.renderer.set_arm(q)
            world.renderer.set_eye(np.zeros(2))
            window = world.renderer.render_window()
            stem = out / f"{pose_name}_{name}"
            _outline(world.renderer.render_full()).save(f"{stem}_eye.png")
            _grey_png(fine_window(window), Path(f"{stem}_fine.png"))
            _grey_png(coarse_window(window), Path(f"{stem}_coarse.png"))
            Image.fromarray(world.renderer.render_third_person()).save(f"{stem}_third_person.png")
            report[pose_name] = {"backend": name, "arm_deg": q.round(2).tolist(), **hand_coverage(world)}
    finally:
        world.close()
    return report


__all__ = ["hand_coverage", "poses", "render_views"]
