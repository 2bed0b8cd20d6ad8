"""Stage-1 GASSOM pre-training on natural-image patch sequences (encoder layer; run once, offline).

docs/model.md §3.11 (measured in docs/tuning.md §10.1): whitened textures (R(f) = f·exp(−(f/f0)⁴), docs/world.md §7.7,
then z-scored) at native resolution; a fixational eye-movement model (Gaussian drift ≈ 1.4 px/frame per axis,
exponential saccades, a new image every ~20 saccades); the fast online rule (one frame of P = 100 patch streams
per update, λ = 0.08/8 on the patch sum, τ = 5k); two scales cut as in ``senses.fovea`` (fine = central 55×55 of
the 110×110 window, coarse = the 110×110 window reduced 2× by one Gaussian-pyramid step); 10×10 patches, stride
5, each zero-mean and unit-norm, flattened row-major (y, x).

Entry points: :func:`pretrain` (returns a GassomState), :func:`pretrain_main` (``pursuit pretrain``), and
:func:`load_shipped_bases` (the bases shipped in ``pursuit/data/stage1_bases.pt``).
"""

from __future__ import annotations

import importlib.resources
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from pursuit.config import ConfigError, Validated, from_dict, param, to_dict
from pursuit.encoder import gassom as gs
from pursuit.rng import numpy_stream, torch_stream
from pursuit.senses.fovea import CENTRE_WINDOW_PX, FOVEA_PX, fine_window, pyramid_reduce

STAGE1_IMAGES = ("grass", "gravel", "brick", "camera", "chelsea", "coffee", "astronaut", "rocket")
SHIPPED = "stage1_bases.pt"


@dataclass(frozen=True, kw_only=True)
class Stage1Config(Validated):
    """Pre-training settings (docs/tuning.md §2, §10.1). Pixel units are image pixels of the native textures."""

    gassom: gs.GassomConfig = param(default_factory=gs.GassomConfig, doc="the GASSOM (fast rule defaults)")
    n_updates: int = param(20_000, low=1, doc="updates; one frame (P streams per scale) each")
    whiten_f0: float = param(0.4, low=0.01, high=0.5, doc="f0 of the whitening filter (cycles/px)")
    drift_px: float = param(1.4, low=0.0, high=20.0, doc="drift SD per frame and axis (NECO D=40 arcmin²/s)")
    saccade_px: float = param(10.0, low=0.0, high=200.0, doc="mean saccade amplitude (exponential), 2° at 5 px/°")
    fixation_frames: float = param(12.0, low=1.0, high=1000.0, doc="mean frames between saccades (exponential)")
    frames_per_image: int = param(240, low=1, doc="frames before switching image (about 20 saccades)")
    rotate: bool = param(True, doc="view each image episode at a random rotation U[0°,360°) (flattens the "
                                   "photos' horizontal/vertical bias, docs/tuning.md §0 orientation criterion)")
    patch_px: int = param(10, low=2, high=55, doc="patch side")
    stride_px: int = param(5, low=1, high=55, doc="patch stride")


def load_images(names: tuple[str, ...] = STAGE1_IMAGES) -> list[np.ndarray]:
    """Grey float32 images in [0, 1] from scikit-image's bundled photos (``skimage.data`` loaders only)."""
    import skimage.color
    import skimage.data

    out = []
    for name in names:
        img = getattr(skimage.data, name)()
        if img.ndim == 3:
            img = skimage.color.rgb2gray(img[..., :3])
        img = img.astype(np.float32)
        out.append(img / 255.0 if img.max() > 1.0 else img)
    return out


def whiten(img: np.ndarray, f0: float = 0.4) -> np.ndarray:
    """Olshausen–Field zero-phase whitening R(f) = f·exp(−(f/f0)⁴) (f in cycles/px), then z-score
    (docs/world.md §7.7).

    The image is mirror-padded by half its size first so that the non-periodic borders do not become
    whitened edges. (H,W) float -> (H,W) float32 with mean 0 and SD 1."""
    h, w = img.shape
    padded = np.pad(img - img.mean(), ((h // 2, h // 2), (w // 2, w // 2)), mode="reflect")
    fy = np.fft.fftfreq(padded.shape[0])[:, None]
    fx = np.fft.fftfreq(padded.shape[1])[None, :]
    f = np.sqrt(fx**2 + fy**2)
    out = np.fft.ifft2(np.fft.fft2(padded) * f * np.exp(-((f / f0) ** 4))).real
    out = out[h // 2 : h // 2 + h, w // 2 : w // 2 + w]
    return ((out - out.mean()) / max(out.std(), 1e-8)).astype(np.float32)


def gaze_path(cfg: Stage1Config, shape: tuple[int, int], n_frames: int, rng: np.random.Generator) -> np.ndarray:
    """Fixational eye movements on one image: (n_frames, 2) window centres (row, col), sub-pixel.

    Drift is Gaussian per frame; saccades (exponential amplitude, uniform direction) follow exponential
    intervals. Positions are reflected into the range where the 110×110 window fits."""
    steps = rng.normal(0.0, cfg.drift_px, size=(n_frames, 2))
    sacc = rng.random(n_frames) < 1.0 / cfg.fixation_frames  # Bernoulli per frame = exponential intervals
    amp = rng.exponential(cfg.saccade_px, size=n_frames)
    ang = rng.uniform(0.0, 2 * np.pi, size=n_frames)
    steps += sacc[:, None] * amp[:, None] * np.stack([np.sin(ang), np.cos(ang)], -1)
    margin = CENTRE_WINDOW_PX / (np.sqrt(2.0) if cfg.rotate else 2.0)  # the (rotated) window stays inside
    lo = margin + 1.0
    hi = np.array(shape, dtype=float) - margin - 2.0
    start = rng.uniform(lo, hi)
    pos = start + np.cumsum(steps, axis=0)
    span = hi - lo  # reflect into [lo, hi]
    pos = np.abs(np.mod(pos - lo, 2 * span) - span)
    return (hi - pos).astype(np.float64)


def windows(img: np.ndarray, centres: np.ndarray, angle_rad: float = 0.0) -> np.ndarray:
    """Bilinear 110×110 windows at sub-pixel centres, the sampling grid rotated by ``angle_rad``.

    img (H,W), centres (T,2) (row, col) -> (T,110,110) float32. Out-of-image samples are reflected."""
    r = np.arange(CENTRE_WINDOW_PX) - (CENTRE_WINDOW_PX - 1) / 2.0
    dy, dx = np.meshgrid(r, r, indexing="ij")
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    rows = centres[:, 0, None, None] + (c * dy - s * dx)[None]
    cols = centres[:, 1, None, None] + (s * dy + c * dx)[None]
    out = ndimage.map_coordinates(img, [rows.ravel(), cols.ravel()], order=1, mode="reflect")
    return out.reshape(len(centres), CENTRE_WINDOW_PX, CENTRE_WINDOW_PX).astype(np.float32)


def patches(win55: torch.Tensor, patch_px: int = 10, stride_px: int = 5) -> torch.Tensor:
    """Overlapping patches, normalised: (T,55,55) -> (T,P,D), P = 100 in row-major (a, b) order, D = 100 row-major."""
    cols = torch.nn.functional.unfold(win55[:, None], kernel_size=patch_px, stride=stride_px)  # (T,D,P)
    return gs.normalise(cols.transpose(1, 2))


def frames_to_input(cfg: Stage1Config, win110: np.ndarray) -> torch.Tensor:
    """(T,110,110) windows -> (T,S=2,P,D) normalised patches; scale 0 = fine, 1 = coarse."""
    fine = torch.from_numpy(np.ascontiguousarray(fine_window(win110)))
    coarse = torch.from_numpy(np.ascontiguousarray(pyramid_reduce(win110)))
    assert fine.shape[-1] == FOVEA_PX and coarse.shape[-1] == FOVEA_PX
    return torch.stack([patches(fine, cfg.patch_px, cfg.stride_px), patches(coarse, cfg.patch_px, cfg.stride_px)], 1)


def stimulus_chunks(cfg: Stage1Config, images: list[np.ndarray], seed: int):
    """Yield (T,2,P,D) patch tensors, one chunk per image episode (the stream breaks between chunks)."""
    rng = numpy_stream(seed, "encoder.stage1.stimulus")
    whitened = [whiten(img, cfg.whiten_f0) for img in images]
    done = 0
    while done < cfg.n_updates:
        img = whitened[rng.integers(len(whitened))]
        n = min(cfg.frames_per_image, cfg.n_updates - done)
        angle = rng.uniform(0.0, 2 * np.pi) if cfg.rotate else 0.0
        yield frames_to_input(cfg, windows(img, gaze_path(cfg, img.shape, n, rng), angle))
        done += n


def pretrain(cfg: Stage1Config, images: list[np.ndarray], seed: int, progress: bool = True) -> gs.GassomState:
    """Learn the two stage-1 GASSOMs (fine, coarse) from fixational patch sequences.

    Args:
        cfg: pre-training config; ``cfg.gassom.dim`` must equal patch_px².
        images: grey (H,W) images, each at least 112 px per side (whitened here).
        seed: root seed (streams ``encoder.init`` and ``encoder.stage1.stimulus``).
        progress: print a line every 2000 updates.

    Returns:
        GassomState with bases (2,N,D,K) (scale 0 fine, 1 coarse).
    """
    g = cfg.gassom
    state = gs.init_state(g, n_scales=2, gen=torch_stream(seed, "encoder.init"))
    t0 = time.perf_counter()
    for chunk in stimulus_chunks(cfg, images, seed):
        belief = None  # new image: the stream breaks, reset every filter state (docs/model.md §3.3)
        for x in chunk:
            x = x[None]  # (1,2,P,D)
            proj = gs.project(state, x)
            post = gs.filter(g, state, gs.energy(proj), belief)
            state = gs.update(g, state, x, proj, post, prev_belief=belief)
            belief = post
            n = int(state.step[0])
            if progress and n % 2000 == 0:
                print(f"stage1 update {n}/{cfg.n_updates}  {time.perf_counter() - t0:.0f}s", flush=True)
    return state


def save_bases(state: gs.GassomState, path: str | Path, meta: dict, transitions: bool = False) -> None:
    """Write state + metadata (plain containers only; ``torch.load(weights_only=True)`` safe), atomically.

    By default only the bases and the step are written (stage 1 is frozen and only its projections are used);
    :func:`load_bases` rebuilds the fixed transition matrix from ``meta["config"]``."""
    path = Path(path)
    data = dict(gs.state_dict(state))
    if not transitions:
        del data["trans"], data["trans_stats"]
    data["meta"] = meta
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(data, tmp)
    tmp.replace(path)


def load_bases(path: str | Path) -> tuple[gs.GassomState, dict]:
    """Read a file written by :func:`save_bases`: (state, meta). A missing transition matrix is rebuilt from
    the saved config when its prior is ``fixed`` (uniform otherwise)."""
    data = torch.load(path, weights_only=True, map_location="cpu")
    meta = data.get("meta", {})
    if "trans" not in data and "log_trans" not in data and "config" in meta:
        g = from_dict(Stage1Config, meta["config"]).gassom
        if g.prior == "fixed" and g.n_nodes == data["bases"].shape[1]:
            data["trans"] = gs.fixed_transition(g).expand(data["bases"].shape[0], -1, -1).clone()
    return gs.load_state(data), meta


def load_shipped_bases() -> gs.GassomState:
    """The pre-trained stage-1 bases shipped with the package (``pursuit/data/stage1_bases.pt``)."""
    ref = importlib.resources.files("pursuit") / "data" / SHIPPED
    with importlib.resources.as_file(ref) as path:
        return load_bases(path)[0]


def sub_lattice(state: gs.GassomState, n_nodes: int) -> gs.GassomState:
    """The nodes of an evenly strided k x k sub-lattice (k² = ``n_nodes``) of a state's side x side lattice, in
    row-major order: every (side/k)-th node along each axis, their bases, and the transition matrix between them
    (rows renormalised) with its statistics. ``n_nodes`` equal to N returns ``state``.

    Raises:
        ConfigError: ``n_nodes`` is not k² with k dividing the lattice's side."""
    n = state.bases.shape[1]
    if n_nodes == n:
        return state
    side, k = math.isqrt(n), math.isqrt(n_nodes)
    if k * k != n_nodes or side * side != n or k == 0 or side % k:
        raise ConfigError(f"{n_nodes} nodes are not an evenly strided square sub-lattice of the {side} x {side} "
                          f"lattice of {n} nodes (k x k with k dividing {side})")
    stride = side // k
    idx = torch.arange(n, device=state.bases.device).view(side, side)[::stride, ::stride].reshape(-1)
    trans = state.trans.index_select(1, idx).index_select(2, idx)
    rows = state.bases.transpose(-1, -2).index_select(1, idx)  # (S,k²,K,D): the storage layout of GassomState
    return replace(state, bases=rows.transpose(-1, -2), trans=trans / trans.sum(-1, keepdim=True),
                   trans_stats=state.trans_stats.index_select(1, idx).index_select(2, idx))


def encoder_stage1(state: gs.GassomState | None, n_nodes: int, device: str | torch.device) -> gs.GassomState:
    """The fixed stage 1 an encoder runs (``EncoderConfig.stage1_nodes`` = ``n_nodes``): ``state``, or the shipped
    bases when None, on ``device``, and with ``n_nodes`` > 0 its :func:`sub_lattice` of that many nodes."""
    s1 = gs.load_state(gs.state_dict(load_shipped_bases() if state is None else state), device)
    try:
        return sub_lattice(s1, n_nodes) if n_nodes else s1
    except ConfigError as err:
        raise ConfigError(f"learner.encoder.stage1_nodes: {err}") from None


def pretrain_main(out_path: str | Path, seed: int = 0, n_updates: int = 20_000) -> dict:
    """``pursuit pretrain --out FILE``: pre-train, score (diagnostics.stage1_report) and save. Returns the
    metadata written (``pursuit pretrain --plot`` then draws the saved bases, ``pursuit.reports.bases``)."""
    from pursuit.encoder import diagnostics

    torch.set_num_threads(1)
    cfg = Stage1Config(n_updates=n_updates)
    t0 = time.perf_counter()
    state = pretrain(cfg, load_images(), seed)
    report = diagnostics.stage1_report(state.bases, patch_px=cfg.patch_px)
    meta = {
        "what": "stage-1 GASSOM bases (scale 0 fine, 1 coarse), pursuit.encoder.stage1.pretrain",
        "seed": seed,
        "images": list(STAGE1_IMAGES),
        "config": to_dict(cfg),
        "seconds": round(time.perf_counter() - t0, 1),
        "torch": str(torch.__version__),
        "report": report,
    }
    save_bases(state, out_path, meta)
    return meta


__all__ = [
    "STAGE1_IMAGES",
    "Stage1Config",
    "encoder_stage1",
    "frames_to_input",
    "gaze_path",
    "load_bases",
    "load_images",
    "load_shipped_bases",
    "patches",
    "pretrain",
    "pretrain_main",
    "save_bases",
    "stimulus_chunks",
    "sub_lattice",
    "whiten",
    "windows",
]
