"""Experiments, Fig. 5: tuning of the stage-2 GASSOM to drifting 2-D cosine gratings (docs/model.md §9.4, docs/tuning.md §9).

Protocol (paper, "Learned Visual Representation"): 10x10 px patches of drifting cosine gratings, wavelengths
3-20 px, velocities -2..2 deg/sample, orientations 0-180°, several phases averaged; the proprioception is fixed at
zero self-motion (arm at home and still, eye at (0°, 0°) and still). Each frame pair x(t-1), x(t) goes through the
learner's own frozen pathway: stage-1 projections p(t-1), p(t) (Eq. 2), then the stage-2 input exactly as
:func:`pursuit.encoder.pathway._stage2_input` builds it for the run's architecture ([p; p_hat] with the predictor,
or [p; p(t-1)]), the same whitening / normalisation as :func:`pursuit.encoder.stage2.prepare_input` in the
stage-2 phase the checkpoint is in, and the response ‖p2‖² per stage-2 node (Eq. 4-5).

Per node: the preferred (velocity, orientation, wavelength) is the argmax of the phase-averaged response; the
direction selectivity index is DSI = (R(v*) − R(−v*)) / (R(v*) + R(−v*)) at the preferred orientation and
wavelength (0 for v* = 0). Velocity v > 0 moves the pattern along its wave vector (cos θ, sin θ), x along columns,
y along rows (the convention of :mod:`pursuit.encoder.diagnostics`), so (θ, v) and (θ + 180°, −v) are the same
stimulus and θ in [0°, 180°) covers every direction.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from pursuit.config import ConfigError, Validated, param
from pursuit.encoder import features as feat
from pursuit.encoder import gassom as gs
from pursuit.encoder import pathway
from pursuit.encoder import stage2 as s2
from pursuit.encoder.diagnostics import kl_from_uniform
from pursuit.encoder.patches import PATCH_PX, normalise_patches
from pursuit.senses.proprio import proprioception, start_readings

SCALES = ("fine", "coarse")


@dataclass(frozen=True, kw_only=True)
class GratingConfig(Validated):
    """The stimulus grid (docs/tuning.md §9: 12 orientations, v in steps of 0.25 deg/sample, 4 phases)."""

    wavelengths_px: tuple[float, ...] = param(tuple(float(w) for w in range(3, 21)), low=2.0,
                                              doc="spatial wavelengths (px of the 10x10 patch)")
    v_max_deg: float = param(2.0, low=0.0, low_open=True, doc="velocities -v_max..v_max deg/sample")
    v_step_deg: float = param(0.25, low=0.0, low_open=True, doc="velocity grid step (deg/sample)")
    n_orientations: int = param(12, low=1, doc="orientations k·180°/n, k = 0..n-1 (also the KL bins)")
    n_phases: int = param(4, low=1, doc="phases 2πk/n averaged (k = 0..n-1)")
    px_per_deg: tuple[float, float] = param((5.0, 2.5), low=0.0, low_open=True,
                                            doc="fine, coarse: 55 px windows over 11° and 22°")
    unaliased_only: bool = param(False, doc="drop stimuli moving >= half a wavelength per frame (temporal "
                                 "aliasing: a 10 px shift of a 5 px grating looks static) from the argmax")
    chunk: int = param(4096, low=1, doc="gratings per batched pass (memory only; results do not depend on it)")

    def _check(self) -> None:
        n = self.v_max_deg / self.v_step_deg
        if abs(n - round(n)) > 1e-6:
            raise ConfigError("v_max_deg must be a multiple of v_step_deg (the grid must hold 0 and every -v)")

    @property
    def velocities_deg(self) -> np.ndarray:
        """(V,) symmetric velocity grid, ascending, with 0 in the middle."""
        n = int(round(self.v_max_deg / self.v_step_deg))
        return np.arange(-n, n + 1) * self.v_step_deg

    @property
    def orientations_deg(self) -> np.ndarray:
        """(O,) orientations in [0, 180)."""
        return np.arange(self.n_orientations) * 180.0 / self.n_orientations


# ------------------------------------------------------------------------------------------------ stimuli
def grating_frames(wavelength_px: Tensor, orientation_deg: Tensor, shift_px: Tensor, phase_rad: Tensor,
                   n_frames: int = 2, size_px: int = PATCH_PX) -> Tensor:
    """Drifting cosine gratings I_t(x, y) = cos(2π (x cos θ + y sin θ − t·shift) / λ + φ).

    Args:
        wavelength_px, orientation_deg, shift_px, phase_rad: (G,) float tensors (broadcastable), shift in px per
            frame along the wave vector.
        n_frames: T frames t = 0..T-1.
        size_px: patch side.

    Returns:
        (G, T, size²) float32 raw frames, pixels row-major (d = 10·row + col), as the patch extractor flattens them.
    """
    yy, xx = torch.meshgrid(torch.arange(size_px, dtype=torch.float64), torch.arange(size_px, dtype=torch.float64),
                            indexing="ij")
    lam, th, sh, ph = (torch.as_tensor(a, dtype=torch.float64)[..., None, None] for a in
                       (wavelength_px, orientation_deg, shift_px, phase_rad))
    th = torch.deg2rad(th)
    d = (xx.flatten() * torch.cos(th) + yy.flatten() * torch.sin(th))  # (G,1,D)
    t = torch.arange(n_frames, dtype=torch.float64)[:, None]  # (T,1)
    return torch.cos(2 * math.pi * (d - t * sh) / lam + ph).to(torch.float32)


def grating_grid(cfg: GratingConfig) -> dict[str, np.ndarray]:
    """Flat (G,) stimulus parameters in (V, O, L, Ph) C order, G = V·O·L·Ph (velocity in deg/sample)."""
    v, o = cfg.velocities_deg, cfg.orientations_deg
    lam = np.asarray(cfg.wavelengths_px, dtype=np.float64)
    ph = 2 * np.pi * np.arange(cfg.n_phases) / cfg.n_phases
    grid = np.meshgrid(v, o, lam, ph, indexing="ij")
    return {k: g.ravel() for k, g in zip(("velocity_deg", "orientation_deg", "wavelength_px", "phase_rad"), grid)}


def grating_pairs(cfg: GratingConfig) -> tuple[Tensor, Tensor]:
    """Normalised frame pairs for both scales: x(t-1), x(t) each (1, S=2, G, 100), the scales differing only in
    the px/deg conversion of the velocity (docs/model.md §2 normalisation, as ``extract_patches`` applies it)."""
    g = grating_grid(cfg)
    frames = [grating_frames(torch.from_numpy(g["wavelength_px"]), torch.from_numpy(g["orientation_deg"]),
                             torch.from_numpy(g["velocity_deg"] * ppd), torch.from_numpy(g["phase_rad"]))
              for ppd in cfg.px_per_deg]  # S x (G,2,D)
    x = normalise_patches(torch.stack(frames, 0)[None])  # (1,S,G,2,D)
    return x[:, :, :, 0], x[:, :, :, 1]


# ------------------------------------------------------------------------------------------------ responses
def still_predictor_input(run_cfg: Any, learner: Any) -> Tensor:
    """u (1, 12): the learner's frozen normalisation of a still arm at home and a still eye at its home."""
    readings = start_readings(np.asarray(run_cfg.world.robot.home_arm_deg), np.asarray(run_cfg.world.eye.home_deg))
    raw = torch.from_numpy(proprioception(readings))[None]  # (1,16): positions at home, all differences 0
    ncfg = replace(run_cfg.learner.proprio_norm, learn=False)
    return feat.normalise(ncfg, learner.proprio_norm, raw)[:, list(feat.PREDICTOR_INPUT_IDX)]


def _frozen_encoder_cfg(enc_cfg: pathway.EncoderConfig) -> pathway.EncoderConfig:
    return replace(enc_cfg, predictor=replace(enc_cfg.predictor, learn=False),
                   stage2=replace(enc_cfg.stage2, learn=False))


def stage2_energy(enc_cfg: pathway.EncoderConfig, enc: pathway.EncoderState, x_prev: Tensor, x_now: Tensor,
                  u: Tensor) -> Tensor:
    """Stage-2 responses ‖p2‖² (1, S, G, M) to frame pairs, through the learner's own (frozen) pathway.

    Args:
        enc_cfg: the run's encoder config (learning is switched off here).
        enc: the learner's encoder state (not modified).
        x_prev, x_now: (1, S, G, 100) normalised patches x(t-1), x(t).
        u: (1, 12) normalised predictor input.
    """
    if enc_cfg.architecture == "sparse_coding":
        raise ValueError("the sparse-coding pathway has no stage 2")
    cfg = _frozen_encoder_cfg(enc_cfg)
    c2 = pathway.stage2_config(cfg)
    whitened = c2.whiten and s2.phase(c2, enc.stage2) == "learn"  # what stage2_step would use now
    p_prev, p_now = gs.project(enc.stage1, x_prev), gs.project(enc.stage1, x_now)  # (1,S,G,N,2), Eq. 2
    keep = torch.ones(1, enc.stage1.bases.shape[0], dtype=torch.bool)  # (1, S) streams of the one trial
    r, _, _ = pathway._stage2_input(cfg, enc, x_now, x_prev, p_now, p_prev, u, keep)  # [p; p_hat] or [x; x_prev]
    y = s2.prepare_input(enc.stage2, r, whitened=whitened, center=c2.center)
    return gs.energy(gs.project(enc.stage2.gassom, y))


def grating_responses(run_cfg: Any, learner: Any, cfg: GratingConfig = GratingConfig()) -> Tensor:
    """Phase-averaged responses (S, M, V, O, L) of every stage-2 node to the grating grid, both scales."""
    x_prev, x_now = grating_pairs(cfg)
    u = still_predictor_input(run_cfg, learner)
    enc_cfg = run_cfg.learner.encoder
    with torch.no_grad():
        parts = [stage2_energy(enc_cfg, learner.encoder, x_prev[:, :, i:i + cfg.chunk], x_now[:, :, i:i + cfg.chunk],
                               u)[0] for i in range(0, x_now.shape[2], cfg.chunk)]
    q = torch.cat(parts, dim=1)  # (S,G,M)
    v, o, n_l = len(cfg.velocities_deg), cfg.n_orientations, len(cfg.wavelengths_px)
    q = q.view(q.shape[0], v, o, n_l, cfg.n_phases, -1).mean(4)  # (S,V,O,L,M)
    return q.permute(0, 4, 1, 2, 3).contiguous()


# ------------------------------------------------------------------------------------------------ statistics
def velocity_variance(v_pref: np.ndarray) -> float:
    """Population variance (ddof = 0) of the preferred velocities, (deg/sample)²."""
    return float(np.var(np.asarray(v_pref, dtype=np.float64)))


def preferences(resp: Tensor, cfg: GratingConfig, tie_rtol: float = 1e-4) -> dict[str, np.ndarray]:
    """Per-node preferences from phase-averaged responses (M, V, O, L) on the symmetric grid of ``cfg``.

    Ties: a shift by a whole number of wavelengths is the same frame pair (e.g. 2 deg/sample = 10 px on the fine
    scale, for λ = 5 or 10 px, equals v = 0), so responses within ``tie_rtol`` of the maximum count as equal and
    the smallest |v| among them wins (a plain argmax would pick v = −2, the first grid entry).

    Returns (M,) arrays: velocity_deg, orientation_deg, wavelength_px, their grid indices, r_max, r_opposite and
    dsi = (R(v*) − R(−v*)) / (R(v*) + R(−v*)) at the preferred orientation and wavelength.
    """
    m, n_v, n_o, n_l = resp.shape
    flat = resp.reshape(m, -1).double()
    top = flat.amax(-1, keepdim=True)
    cand = flat >= top - tie_rtol * top.abs()  # (M, V·O·L)
    slowness = (n_v - (torch.arange(n_v) - n_v // 2).abs()).double()  # larger for smaller |v|
    key = slowness[:, None, None].expand(n_v, n_o, n_l).reshape(1, -1)
    best = torch.where(cand, key, torch.zeros_like(key)).argmax(-1)
    iv, io, il = best // (n_o * n_l), (best // n_l) % n_o, best % n_l
    rows = torch.arange(m)
    r_max = resp[rows, iv, io, il].double()
    r_opp = resp[rows, n_v - 1 - iv, io, il].double()  # grid symmetric: index of -v
    dsi = (r_max - r_opp) / (r_max + r_opp).clamp_min(1e-30)
    return {
        "velocity_deg": cfg.velocities_deg[iv.numpy()],
        "orientation_deg": cfg.orientations_deg[io.numpy()],
        "wavelength_px": np.asarray(cfg.wavelengths_px)[il.numpy()],
        "velocity_idx": iv.numpy(), "orientation_idx": io.numpy(), "wavelength_idx": il.numpy(),
        "r_max": r_max.numpy(), "r_opposite": r_opp.numpy(), "dsi": dsi.numpy(),
    }


def summarise(prefs: dict[str, np.ndarray], cfg: GratingConfig) -> dict[str, float]:
    """Fig. 5 numbers: variance of the preferred velocities, orientation KL from uniform (``n_orientations``
    bins, nats), mean DSI, fraction tuned to |v| ≤ 0.25 deg/sample and to v = 0, and the levels that random
    preferences would give."""
    v = prefs["velocity_deg"]
    return {
        "velocity_variance": velocity_variance(v),
        "orientation_kl": kl_from_uniform(prefs["orientation_idx"], cfg.n_orientations),
        "orientation_kl_bins": cfg.n_orientations,
        "mean_dsi": float(np.mean(prefs["dsi"])),
        "frac_abs_v_le_0.25": float(np.mean(np.abs(v) <= 0.25 + 1e-9)),
        "frac_v_zero": float(np.mean(np.abs(v) < 1e-9)),
        "mean_velocity": float(np.mean(v)),
        # reference levels for preferences drawn uniformly at random: the grid's own variance, and the expected
        # KL of a uniform sample of M nodes in O bins, ≈ (O - 1) / (2M) (a finite-sample bias, not structure)
        "velocity_variance_uniform": velocity_variance(cfg.velocities_deg),
        "orientation_kl_uniform_bias": (cfg.n_orientations - 1) / (2 * len(v)),
    }


def unaliased_mask(cfg: GratingConfig, scale: Literal["fine", "coarse"]) -> Tensor:
    """(V, L) bool: stimuli whose shift per frame is below half a wavelength, |v|·px_per_deg < λ/2 (v = 0 kept)."""
    shift = torch.as_tensor(np.abs(cfg.velocities_deg) * cfg.px_per_deg[SCALES.index(scale)])
    lam = torch.as_tensor(np.asarray(cfg.wavelengths_px, dtype=np.float64))
    return shift[:, None] < lam[None, :] / 2


def grating_tuning(run_cfg: Any, learner_state: Any, scale: Literal["fine", "coarse"] = "fine",
                   cfg: GratingConfig = GratingConfig(), responses: Tensor | None = None) -> dict[str, Any]:
    """Stage-2 grating tuning of one scale (paper Fig. 5A,B).

    Args:
        run_cfg: the run's ``RunConfig``.
        learner_state: a ``LearnerState`` (not modified).
        scale: "fine" (the paper's figure) or "coarse".
        cfg: the stimulus grid.
        responses: (S, M, V, O, L) from :func:`grating_responses`, to summarise both scales from one pass.

    Returns:
        dict with ``scale``, the grid (``velocities_deg`` (V,), ``orientations_deg`` (O,), ``wavelengths_px`` (L,)),
        ``responses`` (M, V, O, L) float32, ``prefs`` (per-node arrays, see :func:`preferences`), ``summary``
        (see :func:`summarise`) and the stage-2 ``phase`` the responses were computed in.
    """
    if responses is None:
        responses = grating_responses(run_cfg, learner_state, cfg)
    resp = responses[SCALES.index(scale)]
    if cfg.unaliased_only:
        resp = resp.masked_fill(~unaliased_mask(cfg, scale)[None, :, None, :], float("-inf"))
    prefs = preferences(resp, cfg)
    enc_cfg = run_cfg.learner.encoder
    return {
        "scale": scale, "architecture": enc_cfg.architecture,
        "phase": s2.phase(pathway.stage2_config(enc_cfg), learner_state.encoder.stage2),
        "velocities_deg": cfg.velocities_deg, "orientations_deg": cfg.orientations_deg,
        "wavelengths_px": np.asarray(cfg.wavelengths_px), "responses": resp.numpy(),
        "prefs": prefs, "summary": summarise(prefs, cfg),
    }


# ------------------------------------------------------------------------------------------------ output
def write_preferences_csv(result: dict[str, Any], path: str | Path) -> Path:
    """One row per node: node, velocity_deg, orientation_deg, wavelength_px, dsi, r_max, r_opposite."""
    path = Path(path)
    p = result["prefs"]
    cols = ("velocity_deg", "orientation_deg", "wavelength_px", "dsi", "r_max", "r_opposite")
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(("node",) + cols)
        for i in range(len(p["velocity_deg"])):
            w.writerow([i] + [f"{float(p[c][i]):.6g}" for c in cols])
    return path


def plot_tuning(result: dict[str, Any], out_png: str | Path) -> list[Path]:
    """Histograms of the preferred velocity and orientation (as Fig. 5A,B) to PNG and PDF, plus the CSV of
    per-node preferences next to them. Returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    p, s = result["prefs"], result["summary"]
    v, o = result["velocities_deg"], result["orientations_deg"]
    dv, do = (v[1] - v[0]) if len(v) > 1 else 1.0, (o[1] - o[0]) if len(o) > 1 else 180.0
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.4))
    ax[0].bar(v, np.bincount(p["velocity_idx"], minlength=len(v)), width=0.9 * dv, color="0.3")
    ax[0].set(xlabel="preferred velocity (deg/sample)", ylabel="nodes",
              title=f"var {s['velocity_variance']:.3f}, |v|≤.25: {s['frac_abs_v_le_0.25']:.0%}")
    ax[1].bar(o, np.bincount(p["orientation_idx"], minlength=len(o)), width=0.9 * do, color="0.3")
    ax[1].axhline(len(p["orientation_idx"]) / len(o), color="C3", lw=1, ls="--")
    ax[1].set(xlabel="preferred orientation (deg)", ylabel="nodes",
              title=f"KL {s['orientation_kl']:.3f} ({len(o)} bins), mean DSI {s['mean_dsi']:.2f}")
    fig.suptitle(f"stage 2, {result['scale']} scale ({result['architecture']}, phase {result['phase']})", fontsize=9)
    fig.tight_layout()
    pdf = out_png.with_suffix(".pdf")
    fig.savefig(out_png, dpi=120)
    fig.savefig(pdf)
    plt.close(fig)
    return [out_png, pdf, write_preferences_csv(result, out_png.with_suffix(".csv"))]


__all__ = [
    "GratingConfig", "grating_frames", "grating_grid", "grating_pairs", "grating_responses", "grating_tuning",
    "plot_tuning", "preferences", "stage2_energy", "still_predictor_input", "summarise", "unaliased_mask",
    "velocity_variance", "write_preferences_csv",
]
