"""Experiments, controller diagnostics (``pursuit diagnose RUN``; docs/controller.md): what the controller logged
while it trained, and measurements of a checkpoint that say what it could have learnt.

* from ``metrics.jsonl``: closed-loop gain and its correlation per axis, policy entropy and top-action
  probability, the logit SD each pathway contributes, the TD error, the advantage-fit residual and the visual
  normaliser's drift (RMS of the z-scored φ_v; 1 when the statistics match the data), per window;
* from the checkpoint, on recorded closed-loop data (test-like trajectories of their own seed, the oracle plus
  random actions, the learner frozen): the held-out ridge R² of the signed slip from φ_v (how well the features
  the actor gets carry the slip), and the reward against the slip (how sharply the reward sees it);
* from the checkpoint, with θ driving as in training (sampled, sighted, the learner frozen): how well the linear
  critic predicts the returns its TD target estimates, beside the best linear fit of those returns on the same
  features (docs/controller.md, "Diagnostics": can a linear critic on f(s) represent the value, and has it).
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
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


def ridge_r2(x: np.ndarray, y: np.ndarray, lam: float = 10.0, train_frac: float = 0.7, seed: int = 0,
             folds: int = 0) -> list[float]:
    """Held-out R² of a ridge regression from x (N, D) to each column of y (N, K): one random split
    (``train_frac``), or with ``folds`` > 1 every sample predicted by the fit on the other folds, which is steadier
    where a few large samples decide a small R² (the TD error's)."""
    idx = np.random.default_rng(seed).permutation(len(x))
    if folds <= 1:
        n = int(train_frac * len(x))
        tr, te = idx[:n], idx[n:]
        w = np.linalg.solve(x[tr].T @ x[tr] + lam * np.eye(x.shape[1]), x[tr].T @ y[tr])
        resid = y[te] - x[te] @ w
        return [float(1 - resid[:, k].var() / y[te, k].var()) for k in range(y.shape[1])]
    pred = np.empty_like(y, dtype=np.float64)
    for fold in range(folds):
        te, tr = idx[fold::folds], np.concatenate([idx[f::folds] for f in range(folds) if f != fold])
        pred[te] = x[te] @ np.linalg.solve(x[tr].T @ x[tr] + lam * np.eye(x.shape[1]), x[tr].T @ y[tr])
    return [float(1 - np.mean((y[:, k] - pred[:, k]) ** 2) / y[:, k].var()) for k in range(y.shape[1])]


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


def realised_returns(reward: np.ndarray, discount: float, average_reward: float) -> np.ndarray:
    """G_t = Σ_{k≥1} ξ^{k−1} (r(t+k) − J), the differential return that the critic's TD target
    r − J + ξ V(s') estimates for V(s_t) (control/nac.py), along one trajectory: (T,) -> (T−1,). ``reward[t]`` is
    r(t), the reward seen at step t for the action of step t − 1, so ``reward[0]`` is not used."""
    g = np.zeros(len(reward) - 1)
    acc = 0.0
    for t in range(len(reward) - 2, -1, -1):  # a loop over time, T ≈ 10³: an analysis, not a hot path
        acc = reward[t + 1] - average_reward + discount * acc
        g[t] = acc
    return g


def _slip_terms(slip: np.ndarray) -> np.ndarray:
    """Quadratic terms of the slip (N, 2) deg/sample, and its magnitude: what a value of |slip| needs. (N, 6)"""
    return np.c_[slip, slip**2, slip[:, :1] * slip[:, 1:], np.linalg.norm(slip, axis=1)]


def return_fit(features: list[np.ndarray], values: list[np.ndarray], rewards: list[np.ndarray], discount: float,
               average_reward: float, slips: list[np.ndarray] | None = None,
               accelerations: list[np.ndarray] | None = None) -> dict:
    """How well the critic's values V(s_t) predict the realised returns G_t (:func:`realised_returns`), and the
    held-out R² (5-fold) of the best linear (ridge) fit of G_t on the same features with a bias, its ceiling.

    Args:
        features, values, rewards: per trajectory, f(s_t) (T, F), V(s_t) (T,) and r(t) (T,).
        discount: ξ; average_reward: J, the critic's average-reward estimate.
        slips: per trajectory, the slip seen at step t (T, 2) deg/sample; with it also the held-out R² of G on the
            slip's quadratic terms (``slip_return_r2``: a value that knew the slip) and on those and f together
            (``features_and_slip_return_r2``: what the features miss of it).
        accelerations: per trajectory, the eye acceleration chosen at step t (T, 2) deg/sample²; with ``slips``
            also the R² on the quadratic terms of the slip and of slip − acceleration (``slip_and_action_return_r2``),
            whose excess over ``slip_return_r2`` is the share of the return that the action decides, and the same
            split of the TD error δ_t = r(t+1) − J + ξV(s_{t+1}) − V(s_t) that the actor learns from
            (``td_action_r2``: the share of var δ that the action explains; the rest is noise to the actor).

    Returns the R² and correlation of V against G, the ceilings, the means of G and V and the sample count; the TD
    error's mean and SD and the R² of δ on f (``td_state_r2``: about 0 for a critic consistent with its own
    target). Each trajectory's last steps are dropped, where the truncated sum misses more than 1e-3 of a
    reward's weight."""
    if not 0.0 <= discount < 1.0:
        raise ValueError(f"discount must be in [0, 1) for a truncated return, got {discount}")
    tail = 1 if discount == 0 else math.ceil(math.log(1e-3) / math.log(discount))
    keep = [max(len(rew) - 1 - tail, 0) for rew in rewards]
    g = np.concatenate([realised_returns(rew, discount, average_reward)[:n] for rew, n in zip(rewards, keep, strict=True)])
    v, f = (np.concatenate([a[:n] for a, n in zip(arrays, keep, strict=True)]) for arrays in (values, features))
    if len(g) < 10:
        raise ValueError(f"{len(g)} usable samples are too few for a fit; use longer or more trajectories")
    td = np.concatenate([rew[1:n + 1] - average_reward + discount * val[1:n + 1] - val[:n]
                         for rew, val, n in zip(rewards, values, keep, strict=True)])  # δ_t, t < n
    var, ones = g.var(), np.ones((len(g), 1))
    out = {"n_samples": len(g), "critic_return_r2": float(1 - np.mean((g - v) ** 2) / var),
           "critic_return_corr": float(np.corrcoef(v, g)[0, 1]) if v.std() > 0 else float("nan"),  # a constant V
           "linear_return_r2": ridge_r2(np.c_[f, ones], g[:, None], folds=5)[0],
           "return_mean": float(g.mean()), "value_mean": float(v.mean()), "return_sd": float(np.sqrt(var)),
           "td_mean": float(td.mean()), "td_sd": float(td.std()), "td_state_r2": ridge_r2(np.c_[f, ones], td[:, None], folds=5)[0]}
    if slips is not None:
        terms = _slip_terms(np.concatenate([a[:n] for a, n in zip(slips, keep, strict=True)]))
        out["slip_return_r2"] = ridge_r2(np.c_[terms, ones], g[:, None], lam=1e-6, folds=5)[0]
        out["features_and_slip_return_r2"] = ridge_r2(np.c_[f, terms, ones], g[:, None], folds=5)[0]
        if accelerations is not None:
            acc = np.concatenate([a[:n] for a, n in zip(accelerations, keep, strict=True)])
            both = np.c_[terms, _slip_terms(terms[:, :2] - acc), ones]
            out["slip_and_action_return_r2"] = ridge_r2(both, g[:, None], lam=1e-6, folds=5)[0]
            out["td_action_r2"] = (ridge_r2(both, td[:, None], lam=1e-6, folds=5)[0]
                                   - ridge_r2(np.c_[terms, ones], td[:, None], lam=1e-6, folds=5)[0])
    return out


def critic_report(run_dir: str | Path, iteration: int | None = None, n_trajectories: int = 4, length_it: int = 500,
                  seed: int = 11) -> dict:
    """:func:`return_fit` for one evaluation checkpoint, on test-like trajectories of their own seed with θ (the
    actor as it acted in training, not θ̄) choosing sampled actions on the real φ_v, the learner frozen. In
    training some steps may be blind (``controller.visual_dropout``), so the critic learnt the value of a mixture;
    this measures it on the sighted policy's states."""
    from pursuit.control.nac import critic_value
    from pursuit.experiments.analyses import load_run_checkpoint
    from pursuit.learn.evaluate import EvalConfig, frozen_learner_config, test_cases
    from pursuit.learn.loop import ACCELERATIONS, learner_step, observation_tensors
    from pursuit.rng import torch_stream
    from pursuit.world.scene import World

    cfg, learner, it = load_run_checkpoint(Path(run_dir), iteration, tested_actor=False)
    lcfg = frozen_learner_config(cfg.learner)
    world = World(cfg.world, seed=cfg.seed)
    traces: dict[str, list] = {"features": [], "values": [], "rewards": [], "slips": [], "accelerations": []}
    try:
        cases = test_cases(EvalConfig(n_trajectories=n_trajectories, length_it=length_it, test_seed=seed), world)
        for i, case in enumerate(cases):
            st = replace(learner, policy_gens=(torch_stream(seed + i, "critic.policy"),))
            step = world.start_test(case.arm_deg, case.texture_index, case.distance_m, case.wrist_deg)
            rows: dict[str, list] = {k: [] for k in traces}
            for _ in range(len(case.arm_deg) - 1):
                decision, st = learner_step(lcfg, st, *observation_tensors([step]), learn=False)
                rows["features"].append(st.features_prev[0].double().numpy())
                rows["values"].append(float(critic_value(st.nac, st.features_prev)[0]))
                rows["rewards"].append(float(decision.reward[0]))
                rows["slips"].append(step.foveated_slip_deg())
                rows["accelerations"].append(ACCELERATIONS[decision.actions[0]])
                step = world.step(decision.actions[0])
            world.end_test()
            for k, rows_k in rows.items():
                traces[k].append(np.asarray(rows_k, dtype=np.float64))
    finally:
        world.close()
    fit = return_fit(**traces, discount=cfg.learner.controller.discount,
                     average_reward=float(learner.nac.average_reward[0]))
    return {"iteration": it, "discount": cfg.learner.controller.discount,
            "average_reward": float(learner.nac.average_reward[0]), **fit}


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
        out["critic"] = critic_report(run_dir, iteration)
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
    if "critic" in out:
        c = out["critic"]
        lines.append(f"critic on θ's own returns (ξ = {c['discount']:g}, {c['n_samples']} samples): R² "
                     f"{c['critic_return_r2']:.3f} (correlation {c['critic_return_corr']:.3f}); held-out linear fits: "
                     f"on the same features {c['linear_return_r2']:.3f}, on the slip's quadratic terms "
                     f"{c['slip_return_r2']:.3f}, on both {c['features_and_slip_return_r2']:.3f}, on the slip's and the "
                     f"action's {c['slip_and_action_return_r2']:.3f}; mean return "
                     f"{c['return_mean']:.3f} (SD {c['return_sd']:.3f}), mean value {c['value_mean']:.3f}")
        lines.append(f"TD error δ: mean {c['td_mean']:.3f}, SD {c['td_sd']:.3f}; share of var δ that the state explains "
                     f"{c['td_state_r2']:.3f}, that the action decides {c['td_action_r2']:.3f} (the actor's signal)")
    lines.append(f"plot: {out['plot']}")
    return "\n".join(lines)
