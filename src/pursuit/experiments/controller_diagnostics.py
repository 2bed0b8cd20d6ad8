"""Experiments, controller diagnostics (``pursuit diagnose RUN``; docs/controller.md): what the controller logged
while it trained, and two measurements of a checkpoint's features that say what it could have learnt.

* from ``metrics.jsonl``: closed-loop gain and its correlation per axis, policy entropy and top-action
  probability, the logit SD each pathway contributes, the TD error, the advantage-fit residual and the visual
  normaliser's drift (RMS of the z-scored φ_v; 1 when the statistics match the data), per window;
* from the checkpoint, on recorded closed-loop data (test-like trajectories of their own seed, the oracle plus
  random actions, the learner frozen): the held-out ridge R² of the signed slip from φ_v (how well the features
  the actor gets carry the slip), and the reward against the slip (how sharply the reward sees it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pursuit.learn.metrics import MetricsSink

WINDOW_KEYS = ("rmse", "rmse_still_eye", "gain_pan", "gain_tilt", "gain_corr_pan", "gain_corr_tilt", "entropy_pan",
               "entropy_tilt", "pmax", "logit_sd_visual", "logit_sd_proprio", "td_error_sq", "advantage_residual_sq",
               "phi_v_z_rms", "at_velocity_limit", "dark_kl", "theta_entropy")


def window_table(run_dir: str | Path) -> list[dict]:
    """The controller columns of every metrics window (missing columns, from older runs, are NaN)."""
    rows = MetricsSink.read(run_dir)
    if not rows:
        raise FileNotFoundError(f"{run_dir} holds no metrics.jsonl rows (has it trained a window yet?)")
    return [{"iteration": r["iteration"], "session_type": r.get("session_type"),
             **{k: r.get(k, float("nan")) for k in WINDOW_KEYS}} for r in rows]


def ridge_r2(x: np.ndarray, y: np.ndarray, lam: float = 10.0, train_frac: float = 0.7, seed: int = 0) -> list[float]:
    """Held-out R² of a ridge regression from x (N, D) to each column of y (N, K), random split."""
    idx = np.random.default_rng(seed).permutation(len(x))
    n = int(train_frac * len(x))
    tr, te = idx[:n], idx[n:]
    w = np.linalg.solve(x[tr].T @ x[tr] + lam * np.eye(x.shape[1]), x[tr].T @ y[tr])
    resid = y[te] - x[te] @ w
    return [float(1 - resid[:, k].var() / y[te, k].var()) for k in range(y.shape[1])]


def reward_vs_slip(reward: np.ndarray, slip: np.ndarray, edges=(0, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4)) -> list[dict]:
    """Mean reward per bin of the slip's magnitude |slip| (deg/sample)."""
    mag = np.linalg.norm(slip, axis=1)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (mag >= lo) & (mag < hi)
        if m.any():
            out.append({"slip_low": lo, "slip_high": hi, "n": int(m.sum()), "reward": float(reward[m].mean())})
    return out


def feature_report(run_dir: str | Path, iteration: int | None = None, n_trajectories: int = 4,
                   length_it: int = 500, explore: float = 0.5, seed: int = 11) -> dict:
    """Slip read-out R² and reward-versus-slip on the hand, for one evaluation checkpoint."""
    from pursuit.experiments.analyses import load_run_checkpoint
    from pursuit.learn.evaluate import EvalConfig, frozen_learner_config, test_cases
    from pursuit.learn.references import record
    from pursuit.world.scene import World

    cfg, learner, it = load_run_checkpoint(Path(run_dir), iteration)
    world = World(cfg.world, seed=cfg.seed)
    try:
        cases = test_cases(EvalConfig(n_trajectories=n_trajectories, length_it=length_it, test_seed=seed), world)
        data = record(world, frozen_learner_config(cfg.learner), learner, cases, explore, seed)
    finally:
        world.close()
    slip, phi_v = data.ideal.double().numpy(), data.phi_v.double().numpy()
    r2 = ridge_r2(phi_v, slip)
    return {"iteration": it, "n_samples": len(slip), "slip_readout_r2_pan": r2[0], "slip_readout_r2_tilt": r2[1],
            "reward_vs_slip_hand": reward_vs_slip(data.reward.double().numpy(), slip)}


def plot_windows(rows: list[dict], path: Path) -> Path:
    """Four panels against iterations: RMSE (with the still eye), gain, entropy and pmax, pathway logit SDs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = np.array([r["iteration"] for r in rows]) / 1000
    col = {k: np.array([r[k] for r in rows], float) for k in WINDOW_KEYS}
    fig, ax = plt.subplots(1, 4, figsize=(15, 3.2))
    ax[0].plot(it, col["rmse"], label="online RMSE")
    ax[0].plot(it, col["rmse_still_eye"], "--", color="0.5", label="eye held still")
    ax[0].set(ylabel="deg/sample", title="tracking (training, sampled)")
    ax[1].plot(it, col["gain_pan"], label="gain pan")
    ax[1].plot(it, col["gain_tilt"], label="gain tilt")
    ax[1].axhline(1, color="0.5", ls="--", lw=1)
    ax[1].set(title="closed-loop gain (1 = pursuit)")
    ax[2].plot(it, col["entropy_pan"], label="entropy pan")
    ax[2].plot(it, col["entropy_tilt"], label="entropy tilt")
    ax[2].plot(it, col["pmax"], label="top-action probability")
    if np.isfinite(col["dark_kl"]).any():  # controller.dark_policy_step > 0
        ax[2].plot(it, col["dark_kl"], label="dark policy's KL from the sighted")
    if np.isfinite(col["theta_entropy"]).any():  # the entropy of θ itself where θ_D drives the blind steps
        ax[2].plot(it, col["theta_entropy"], label="entropy of theta (mean of the axes)")
    ax[2].set(title="policy (ln 11 = 2.40 nats)")
    ax[3].semilogy(it, col["logit_sd_visual"], label="visual pathway")
    ax[3].semilogy(it, col["logit_sd_proprio"], label="proprioceptive pathway")
    ax[3].set(title="logit SD per pathway")
    for a in ax:
        a.set_xlabel("iterations (thousands)")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def diagnose(run_dir: str | Path, features: bool = True, iteration: int | None = None) -> dict:
    """Everything above for one run; writes ``RUN/diagnostics.json`` and ``RUN/diagnostics.png``."""
    run_dir = Path(run_dir)
    rows = window_table(run_dir)
    out = {"windows": rows, "plot": str(plot_windows(rows, run_dir / "diagnostics.png"))}
    if features:
        out["features"] = feature_report(run_dir, iteration)
    (run_dir / "diagnostics.json").write_text(json.dumps(out, indent=1))
    return out


def format_report(out: dict, last: int = 12) -> str:
    """A plain-text table of the last windows and the feature numbers."""
    keys = ("rmse", "rmse_still_eye", "gain_pan", "gain_tilt", "entropy_pan", "pmax", "logit_sd_visual",
            "logit_sd_proprio", "phi_v_z_rms")
    lines = ["iteration type " + " ".join(f"{k[:14]:>14}" for k in keys)]
    for r in out["windows"][-last:]:
        lines.append(f"{r['iteration']:>9} {r['session_type']!s:>4} " + " ".join(f"{r[k]:>14.4g}" for k in keys))
    if "features" in out:
        f = out["features"]
        lines.append(f"checkpoint {f['iteration']}: slip read-out R² (held-out ridge from φ_v) pan "
                     f"{f['slip_readout_r2_pan']:.3f}, tilt {f['slip_readout_r2_tilt']:.3f} ({f['n_samples']} samples)")
        lines.append("reward against |slip| on the hand: " + ", ".join(
            f"[{b['slip_low']:g}, {b['slip_high']:g}) {b['reward']:.3f}" for b in f["reward_vs_slip_hand"]))
    lines.append(f"plot: {out['plot']}")
    return "\n".join(lines)
