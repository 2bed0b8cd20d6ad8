"""Reports: the paper's figures from saved run artifacts alone (``RUN/analysis/*``; nothing is recomputed).

Every figure function takes the loaded runs (:mod:`pursuit.reports.artifacts`) and an output folder, writes
``NAME.png``, ``NAME.pdf`` and the CSV behind the plot, and returns a :class:`Figure` whose ``numbers`` feed the
report's claims table. Call one alone with ``pursuit figure NAME RUN... --out DIR``.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pursuit.experiments.gabor import FREQ_BOUNDS_CYC_PER_PX
from pursuit.experiments.stats import paired_comparison
from pursuit.reports.artifacts import (
    ARCH_LABELS,
    CONDITIONS,
    LABELS,
    Figure,
    MissingArtifact,
    RunArtifacts,
    by_architecture,
    drawing,
    mean_sem,
    pyplot,
    save_figure,
)


# ------------------------------------------------------------------------------------------ Fig. 4A,B
def fig_bases(runs: list[RunArtifacts], out_dir: Path) -> Figure:
    """Stage-1 bases (the shipped ones every run starts from; stage 1 is fixed during training)."""
    from pursuit.encoder.stage1 import load_shipped_bases
    from pursuit.reports.bases import plot_bases

    state = load_shipped_bases()
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    png = Path(out_dir) / "fig4ab_bases.png"
    paths = plot_bases(state, png) if drawing() else [png, png.with_suffix(".pdf")]
    b = state.bases.numpy()
    rows = [[s, n, k, *b[s, n, :, k].round(6).tolist()] for s in range(b.shape[0]) for n in range(b.shape[1])
            for k in range(b.shape[3])]
    csv_path = Path(out_dir) / "fig4ab_bases.csv"
    with csv_path.open("w", newline="") as fh:
        csv.writer(fh).writerows([["scale", "node", "vector", *[f"px{i}" for i in range(b.shape[2])]], *rows])
    return Figure("bases", paths + [csv_path], {})


# ------------------------------------------------------------------------------------------ Fig. 4C,D
def fig_prediction(runs: list[RunArtifacts], out_dir: Path) -> Figure:
    """Mean cos(p̂, p) per node against the spatial frequency of its Gabor fit, per scale (predictive runs)."""
    plt = pyplot()
    pred = [r.extra["prediction"] for r in runs if "prediction" in r.extra]
    if not pred:
        raise MissingArtifact("no run has analysis/prediction.json (only predictive runs make it)")
    freq = np.asarray(pred[0]["gabor_freq_cyc_per_px"])  # stage 1 is shared: the fits are the same for all runs
    n_fit = freq.shape[1]  # fits may cover only the first nodes (prediction.gabor_nodes)
    cos_hat = np.mean([p["cos_predicted"] for p in pred], axis=0)[:, :n_fit]  # (S,N)
    cos_id = np.mean([p["cos_identity"] for p in pred], axis=0)[:, :n_fit]
    r2 = np.asarray(pred[0]["gabor_r2"])
    # a poor fit, or one pinned at the lowest frequency allowed (an envelope holding under a cycle: the frequency
    # is then undetermined), has no meaningful frequency
    good = np.isfinite(freq) & (r2 >= 0.5) & (freq > 1.05 * FREQ_BOUNDS_CYC_PER_PX[0])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    numbers, rows = {}, []
    for s, (ax, scale) in enumerate(zip(axes, ("fine", "coarse"))):
        g = good[s]
        ax.scatter(freq[s, g], cos_hat[s, g], s=6, c="k", label="predictor")
        ax.scatter(freq[s, g], cos_id[s, g], s=6, c="C1", alpha=0.5, label="identity p(t−1)")
        rho = _spearman(freq[s, g], cos_hat[s, g]) if g.sum() > 2 else float("nan")
        numbers[f"fitted_{scale}"] = int(g.sum())
        numbers[f"spearman_{scale}"] = rho
        numbers[f"mean_cos_{scale}"] = float(cos_hat[s].mean())
        numbers[f"mean_cos_identity_{scale}"] = float(cos_id[s].mean())
        ax.set(xlabel="spatial frequency of the Gabor fit (cycles/px)", ylabel="mean cosine similarity",
               title=f"{'CD'[s]}  {scale}: Spearman ρ = {rho:.2f}, {g.sum()} fitted nodes")
        ax.legend(fontsize=7)
        rows += [[scale, n, float(freq[s, n]), float(r2[s, n]), float(cos_hat[s, n]), float(cos_id[s, n])]
                 for n in range(freq.shape[1])]
    fig.suptitle(f"prediction accuracy, {len(pred)} predictive run(s); nodes with a Gabor fit R² ≥ 0.5 above the "
                 f"lowest frequency bound", fontsize=8)
    paths = save_figure(fig, Path(out_dir), "fig4cd_prediction", ["scale", "node", "freq_cyc_per_px", "gabor_r2",
                                                             "cos_predicted", "cos_identity"], rows)
    return Figure("prediction", paths, numbers)


def _spearman(x, y) -> float:
    from scipy.stats import spearmanr

    return float(spearmanr(x, y).statistic)


# ------------------------------------------------------------------------------------------------ Fig. 5
def fig_tuning(runs: list[RunArtifacts], out_dir: Path) -> Figure:
    """Histograms of preferred velocity and orientation (fine scale), with and without prediction; the variance
    of the preferred velocities and the orientation KL are the mean over training trials."""
    plt = pyplot()
    groups = {a: [r.extra["tuning"] for r in rs if "tuning" in r.extra] for a, rs in by_architecture(runs).items()}
    groups = {a: g for a, g in groups.items() if g}
    if not groups:
        raise MissingArtifact("no run has analysis/tuning.json")
    fig, axes = plt.subplots(2, len(groups), figsize=(4.5 * len(groups), 5.6), squeeze=False)
    numbers, rows = {}, []
    for j, (arch, tunings) in enumerate(groups.items()):
        fine = [t["fine"] for t in tunings]
        v_grid, o_grid = np.asarray(fine[0]["velocities_deg"]), np.asarray(fine[0]["orientations_deg"])
        v = np.concatenate([f["velocity_deg"] for f in fine])
        o = np.concatenate([f["orientation_deg"] for f in fine])
        var = float(np.mean([f["summary"]["velocity_variance"] for f in fine]))
        kl = float(np.mean([f["summary"]["orientation_kl"] for f in fine]))
        numbers[f"{arch}/velocity_variance"], numbers[f"{arch}/orientation_kl"] = var, kl
        dv = v_grid[1] - v_grid[0] if len(v_grid) > 1 else 1.0
        do = o_grid[1] - o_grid[0] if len(o_grid) > 1 else 180.0
        axes[0, j].hist(v, bins=np.append(v_grid - dv / 2, v_grid[-1] + dv / 2), color="0.3")
        axes[0, j].set(xlabel="preferred velocity (deg/sample)", ylabel="nodes",
                       title=f"{ARCH_LABELS.get(arch, arch)}\nvariance {var:.3f}")
        axes[1, j].hist(o, bins=np.append(o_grid - do / 2, o_grid[-1] + do / 2), color="0.3")
        axes[1, j].set(xlabel="preferred orientation (deg)", ylabel="nodes", title=f"KL from uniform {kl:.4f}")
        rows += [[arch, i, f["summary"]["velocity_variance"], f["summary"]["orientation_kl"],
                  f["summary"]["frac_abs_v_le_0.25"]] for i, f in enumerate(fine)]
    fig.suptitle("stage-2 tuning to drifting gratings, fine scale (paper: variance 0.3660 vs 0.4286, "
                 "KL 0.0113 vs 0.0397)", fontsize=8)
    paths = save_figure(fig, Path(out_dir), "fig5_tuning", ["architecture", "trial", "velocity_variance", "orientation_kl",
                                                      "frac_abs_v_le_0.25"], rows)
    return Figure("tuning", paths, numbers)


# ------------------------------------------------------------------------------------------------ Fig. 6
def fig_curves(runs: list[RunArtifacts], out_dir: Path) -> Figure:
    """Tracking RMSE at each checkpoint per condition, mean ± s.e.m. over trajectories × training trials, for
    each architecture (the paper's Fig. 6 is the predictive one), with the still eye as a reference. Every point
    uses the same test trajectories (the curve's; the final checkpoint's larger set is Fig. 12's)."""
    plt = pyplot()
    groups = by_architecture(runs)
    fig, axes = plt.subplots(1, len(groups), figsize=(4.4 * len(groups), 3.6), squeeze=False, sharey=True)
    numbers, rows = {}, []
    for ax, (arch, rs) in zip(axes[0], groups.items()):
        iterations = sorted(set.intersection(*[set(r.tracking) for r in rs]))
        # the same test trajectories at every checkpoint: the final test set starts with the curve's
        n_same = min(len(r.tracking[it]["vision_proprio"]) for r in rs for it in iterations)
        for c, condition in enumerate(CONDITIONS):
            stats = [mean_sem(np.concatenate([r.tracking[it][condition][:n_same] for r in rs])) for it in iterations]
            m, e = np.array(stats).T
            ax.errorbar(np.asarray(iterations) / 1000, m, yerr=e, marker="o", ms=3, capsize=2, label=LABELS[condition],
                        color=f"C{c}")
            rows += [[arch, it, condition, mi, ei, len(rs)] for it, mi, ei in zip(iterations, m, e)]
            numbers[f"{arch}/{condition}/final"] = float(m[-1])
            numbers[f"{arch}/{condition}/final_sem"] = float(e[-1])
            numbers[f"{arch}/{condition}/start"] = float(m[0])
            numbers[f"{arch}/{condition}/start_sem"] = float(e[0])
        last = [r.tracking[iterations[-1]] for r in rs]
        if all("vision_proprio_greedy" in t for t in last):
            greedy = mean_sem(np.concatenate([t["vision_proprio_greedy"][:n_same] for t in last]))
            numbers[f"{arch}/vision_proprio_greedy/final"] = greedy[0]
            ax.errorbar([iterations[-1] / 1000], [greedy[0]], yerr=[greedy[1]], marker="*", ms=8, color="C0", ls="",
                        label="V+P, most probable action")
            rows.append([arch, iterations[-1], "vision_proprio_greedy", greedy[0], greedy[1], len(rs)])
        still = mean_sem(np.concatenate([r.tracking[iterations[-1]]["still_eye"][:n_same] for r in rs]))
        numbers[f"{arch}/still_eye"], numbers[f"{arch}/still_eye_sem"] = still
        ax.axhline(still[0], color="0.5", ls="--", lw=1, label="eye held still")
        for key, label, style in (("supervised", "supervised actor (same features)", ":"),
                                  ("supervised_proprio", "supervised actor, proprioception alone", (0, (1, 3))),
                                  ("distilled_proprio", "distilled from the actor, proprioception alone", (0, (3, 1, 1, 1))),
                                  ("oracle", "oracle", "-.")):
            if all(key in t for t in last):  # reachability references, at the final checkpoint
                ref = mean_sem(np.concatenate([t[key][:n_same] for t in last]))
                numbers[f"{arch}/{key}"] = ref[0]
                ax.axhline(ref[0], color="0.3", ls=style, lw=1, label=label)
                rows.append([arch, iterations[-1], key, ref[0], ref[1], len(rs)])
        ax.set(xlabel="training iterations (thousands)", title=f"{ARCH_LABELS.get(arch, arch)}, {len(rs)} trial(s)")
        rows.append([arch, iterations[-1], "still_eye", still[0], still[1], len(rs)])
    axes[0, 0].set_ylabel("RMSE (deg/sample)")
    axes[0, 0].legend(fontsize=7)
    paths = save_figure(fig, Path(out_dir), "fig6_learning_curves", ["architecture", "iteration", "condition", "rmse_mean",
                                                               "rmse_sem", "trials"], rows)
    return Figure("curves", paths, numbers)


# ------------------------------------------------------------------------------------------ Figs. 8, 9
def fig_frequency(runs: list[RunArtifacts], out_dir: Path) -> Figure:
    """Fig. 8: eye-velocity traces at each frequency (first predictive run); Fig. 9: velocity gain and phase
    against frequency per condition (mean ± s.e.m. over predictive trials). Human data: see the figure note."""
    plt = pyplot()
    pred = [r for r in by_architecture(runs).get("predictive", []) if "frequency" in r.extra]
    if not pred:
        raise MissingArtifact("no predictive run has analysis/frequency.json")
    freqs = pred[0].extra["frequency"]["frequencies_hz"]
    traces = np.load(pred[0].run_dir / "analysis" / "frequency.npz")
    fig8, ax8 = plt.subplots(len(CONDITIONS), len(freqs), figsize=(2.6 * len(freqs), 6), squeeze=False, sharey=True)
    for i, condition in enumerate(CONDITIONS):
        for j, f in enumerate(freqs):
            ax = ax8[i, j]
            ax.plot(traces[f"{condition}/{f:g}/target"][:, 0], color="0.6", lw=1, label="target")
            ax.plot(traces[f"{condition}/{f:g}/eye"][:, 0], color=f"C{i}", lw=1, label="eye")
            ax.set_title(f"{LABELS[condition]}, {f:g} Hz", fontsize=7)
            if j == 0:
                ax.set_ylabel("pan velocity (deg/sample)", fontsize=7)
    ax8[0, 0].legend(fontsize=6)
    rows8 = [[condition, f, t, float(traces[f"{condition}/{f:g}/target"][t, 0]), float(traces[f"{condition}/{f:g}/eye"][t, 0])]
             for condition in CONDITIONS for f in freqs for t in range(len(traces[f"{condition}/{f:g}/eye"]))]
    paths = save_figure(fig8, Path(out_dir), "fig8_frequency_traces", ["condition", "freq_hz", "sample", "target_pan",
                                                                 "eye_pan"], rows8)
    fig, (ax_g, ax_p) = plt.subplots(1, 2, figsize=(9, 3.6))
    numbers, rows = {}, []
    for c, condition in enumerate(CONDITIONS):
        gains = np.array([[r.extra["frequency"][f"{condition}/{f:g}"]["gain"] for f in freqs] for r in pred])
        phases = np.array([[r.extra["frequency"][f"{condition}/{f:g}"]["phase_deg"] for f in freqs] for r in pred])
        g_m, p_m = gains.mean(0), phases.mean(0)
        g_e = gains.std(0, ddof=1) / math.sqrt(len(pred)) if len(pred) > 1 else np.zeros_like(g_m)
        p_e = phases.std(0, ddof=1) / math.sqrt(len(pred)) if len(pred) > 1 else np.zeros_like(p_m)
        ax_g.errorbar(freqs, g_m, yerr=g_e, marker="o", capsize=2, color=f"C{c}", label=LABELS[condition])
        ax_p.errorbar(freqs, p_m, yerr=p_e, marker="o", capsize=2, color=f"C{c}", label=LABELS[condition])
        for j, f in enumerate(freqs):
            numbers[f"{condition}/{f:g}/gain"], numbers[f"{condition}/{f:g}/phase_deg"] = float(g_m[j]), float(p_m[j])
            # over trials; with one trial there is no uncertainty to compare against (NaN: verdicts inconclusive)
            numbers[f"{condition}/{f:g}/gain_sem"] = float(g_e[j]) if len(pred) > 1 else math.nan
            numbers[f"{condition}/{f:g}/phase_deg_sem"] = float(p_e[j]) if len(pred) > 1 else math.nan
            rows.append([condition, f, float(g_m[j]), float(g_e[j]), float(p_m[j]), float(p_e[j]), len(pred)])
    f_line = np.linspace(min(freqs), max(freqs), 50)
    for delay_ms, ls in ((150, ":"), (30, "-.")):  # Gauthier et al. 1988 delays as pure-delay phase (arithmetic)
        ax_p.plot(f_line, -360 * f_line * delay_ms / 1000, color="0.5", ls=ls, lw=1,
                  label=f"pure {delay_ms} ms delay (human eye-alone / hand, Gauthier 1988)")
    ax_g.set(xlabel="frequency (Hz)", ylabel="velocity gain", title="A  gain (model)")
    ax_g.ticklabel_format(axis="y", useOffset=False)
    ax_p.set(xlabel="frequency (Hz)", ylabel="phase (deg, negative = lag)", title="B  phase (model)")
    ax_g.legend(fontsize=6)
    ax_p.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)  # outside: no point hidden
    fig.text(0.01, 0.005, "Human reference (Vercher et al. 1993, Figs. 2–3): no numbers available to us, shown "
             "qualitatively only: higher gain and less lag for self-moved targets.", fontsize=6)
    paths += save_figure(fig, Path(out_dir), "fig9_frequency_response", ["condition", "freq_hz", "gain_mean", "gain_sem",
                                                                   "phase_deg_mean", "phase_deg_sem", "trials"], rows)
    return Figure("frequency", paths, numbers)


# ----------------------------------------------------------------------------------------------- Fig. 10
def fig_heatmaps(runs: list[RunArtifacts], out_dir: Path, half_width_m: float = 0.1, bins: int = 40) -> Figure:
    """2-D histograms of the gaze's intersection with the palm plane, per condition (predictive runs, final
    checkpoint, every test trajectory), with the spread (median distance from the palm centre) per condition."""
    plt = pyplot()
    pred = by_architecture(runs).get("predictive", [])
    if not pred:
        raise MissingArtifact("no predictive run")
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.5))
    edges = np.linspace(-half_width_m, half_width_m, bins + 1)
    numbers, rows = {}, []
    for ax, condition in zip(axes, CONDITIONS):
        pts = np.concatenate([np.load(r.run_dir / "analysis" / f"gaze_{r.final_iteration:07d}.npz")[condition]
                              .reshape(-1, 2) for r in pred])
        finite = np.all(np.isfinite(pts), axis=1)
        h, _, _ = np.histogram2d(pts[finite, 0], pts[finite, 1], bins=[edges, edges])
        ax.imshow(h.T, origin="lower", extent=[edges[0] * 100, edges[-1] * 100] * 2, cmap="hot")
        ax.plot(0, 0, "c+", ms=10)
        # median, not RMS: a gaze nearly parallel to the palm meets its plane metres away
        spread = float(np.median(np.hypot(*pts[finite].T))) if finite.any() else float("nan")
        numbers[f"{condition}/spread_m"] = spread
        ax.set(xlabel="palm x (cm)", ylabel="palm y (cm)", title=f"{LABELS[condition]}\nmedian distance {spread * 100:.1f} cm")
        rows += [[condition, float(edges[i]), float(edges[j]), int(h[i, j])] for i in range(bins) for j in range(bins)
                 if h[i, j] > 0]
    paths = save_figure(fig, Path(out_dir), "fig10_gaze_heatmaps", ["condition", "x_m", "y_m", "count"], rows)
    return Figure("heatmaps", paths, numbers)


# ----------------------------------------------------------------------------------------------- Fig. 12
def ablation_statistics(runs: list[RunArtifacts]) -> list[dict]:
    """Paired comparisons of each architecture against the predictive one, per condition, on the final test
    trajectories paired by (training trial, trajectory)."""
    groups = by_architecture(runs)
    if "predictive" not in groups:
        raise MissingArtifact("the ablation needs predictive runs")
    out = []
    ref_by_seed = {r.seed: r for r in groups["predictive"]}
    for arch, rs in groups.items():
        if arch == "predictive":
            continue
        pairs = [(ref_by_seed[r.seed], r) for r in rs if r.seed in ref_by_seed]
        for condition in CONDITIONS:
            ref = np.concatenate([a.tracking[a.final_iteration][condition] for a, _ in pairs])
            other = np.concatenate([b.tracking[b.final_iteration][condition] for _, b in pairs])
            out.append({"architecture": arch, "condition": condition, **paired_comparison(ref, other)})
    return out


def fig_ablation(runs: list[RunArtifacts], out_dir: Path) -> Figure:
    """Fig. 12: final tracking RMSE of each architecture in each condition (mean ± s.e.m.), with paired t-tests
    and Cohen's d against the predictive model."""
    plt = pyplot()
    groups = by_architecture(runs)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    width = 0.8 / len(groups)
    for k, (arch, rs) in enumerate(groups.items()):
        ms = [mean_sem(np.concatenate([r.tracking[r.final_iteration][c] for r in rs])) for c in CONDITIONS]
        m, e = np.array(ms).T
        ax.bar(np.arange(3) + (k - (len(groups) - 1) / 2) * width, m, width, yerr=e, capsize=2,
               label=f"{ARCH_LABELS.get(arch, arch)}, {len(rs)} trial(s)")
    stats = ablation_statistics(runs)
    ax.set_xticks(np.arange(3), [LABELS[c] for c in CONDITIONS])
    ax.set_ylabel("tracking RMSE (deg/sample)")
    ax.legend(fontsize=7)
    header = ["architecture", "condition", "n", "mean_reference", "mean_other", "mean_difference", "t", "p",
              "cohens_d", "cohens_dz"]
    rows = [[s[h] for h in header] for s in stats]
    paths = save_figure(fig, Path(out_dir), "fig12_ablation", header, rows)
    return Figure("ablation", paths, {"stats": stats})


# ------------------------------------------------------------------------------------ appearance robustness
def fig_appearance(runs: list[RunArtifacts], out_dir: Path) -> Figure:
    """Fraction of time the gaze stays within the on-hand radius of the palm centre, wrist fixed vs moving
    sinusoidally, per condition and architecture (mean ± s.e.m. over trajectories × trials)."""
    plt = pyplot()
    groups = {a: [r.extra["appearance"] for r in rs if "appearance" in r.extra] for a, rs in by_architecture(runs).items()}
    groups = {a: g for a, g in groups.items() if g}
    if not groups:
        raise MissingArtifact("no run has analysis/appearance.json")
    fig, axes = plt.subplots(1, len(groups), figsize=(4.2 * len(groups), 3.4), squeeze=False, sharey=True)
    numbers, rows = {}, []
    for ax, (arch, items) in zip(axes[0], groups.items()):
        for k, key in enumerate(("on_hand_fixed_wrist", "on_hand")):
            ms = [mean_sem(np.concatenate([a[c][key] for a in items])) for c in CONDITIONS]
            m, e = np.array(ms).T
            ax.bar(np.arange(3) + (k - 0.5) * 0.4, m, 0.4, yerr=e, capsize=2,
                   label="wrist fixed" if k == 0 else "wrist moving", color="0.6" if k == 0 else "C3")
            for c, mi, ei in zip(CONDITIONS, m, e):
                numbers[f"{arch}/{c}/{key}"], numbers[f"{arch}/{c}/{key}_sem"] = float(mi), float(ei)
                rows.append([arch, c, key, float(mi), float(ei)])
        ax.set_xticks(np.arange(3), ["V+P", "V", "P"])
        ax.set_title(ARCH_LABELS.get(arch, arch), fontsize=9)
    radius = next(iter(groups.values()))[0]["on_hand_radius_m"]
    axes[0, 0].set_ylabel(f"time with gaze within {radius * 100:g} cm of the palm")
    axes[0, 0].legend(fontsize=7)
    paths = save_figure(fig, Path(out_dir), "appearance_robustness", ["architecture", "condition", "measure", "mean", "sem"],
                  rows)
    return Figure("appearance", paths, numbers)


# ------------------------------------------------------------------------------------------------- video
def fig_video(runs: list[RunArtifacts], out_dir: Path, scale: int = 3, fps: int = 25) -> Figure:
    """Animated GIF of the eye's fine fovea while tracking the first final test trajectory, the three conditions
    side by side (first predictive run; 25 frames/s = the paper's 40 ms iteration)."""
    from PIL import Image

    pred = [r for r in by_architecture(runs).get("predictive", [])
            if (r.run_dir / "analysis" / f"frames_{r.final_iteration:07d}.npz").exists()]
    if not pred:
        raise MissingArtifact("no predictive run has analysis/frames_*.npz")
    frames = np.load(pred[0].run_dir / "analysis" / f"frames_{pred[0].final_iteration:07d}.npz")
    clips = [frames[c] for c in CONDITIONS]  # (T,55,55) each
    gap = np.full((clips[0].shape[0], clips[0].shape[1], 4), 255, np.uint8)
    strip = np.concatenate([part for c in clips for part in (c, gap)][:-1], axis=2)
    images = [Image.fromarray(f).resize((f.shape[1] * scale, f.shape[0] * scale), Image.NEAREST) for f in strip]
    out_dir.mkdir(parents=True, exist_ok=True)
    path = Path(out_dir) / "tracking_video.gif"
    if drawing():
        images[0].save(path, save_all=True, append_images=images[1:], duration=1000 // fps, loop=0)
    return Figure("video", [path], {"frames": len(images), "order": list(CONDITIONS)})


FIGURES: dict[str, Callable[[list[RunArtifacts], Path], Figure]] = {
    "bases": fig_bases, "prediction": fig_prediction, "tuning": fig_tuning, "curves": fig_curves,
    "frequency": fig_frequency, "heatmaps": fig_heatmaps, "ablation": fig_ablation, "appearance": fig_appearance,
    "video": fig_video,
}
