"""Learn layer, runs: a training run is a folder holding the resolved config, metrics, evaluation checkpoints
(every 80,000 iterations and at 0, for Fig. 6) and the latest resume checkpoint. A killed run continues from its
last resume checkpoint exactly as if it had not stopped."""

from __future__ import annotations

import json
import logging
import platform
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import torch

from pursuit import __version__
from pursuit.config import ConfigError, load_toml, save_toml, to_dict
from pursuit.control.nac import NacState
from pursuit.encoder import features as feat
from pursuit.encoder import pathway
from pursuit.learn.checkpoint import load_checkpoint, save_checkpoint
from pursuit.learn.loop import (
    LearnerState,
    check_finite,
    init_learner,
    learner_step,
    observation_tensors,
    step_metrics,
    window_diagnostics,
    window_row,
)
from pursuit.learn.metrics import MetricsSink, MetricWindow
from pursuit.settings import RunConfig
from pursuit.world.scene import World

log = logging.getLogger(__name__)
RESUME_FILE = "resume.pt"


class DivergenceError(RuntimeError):
    """Training stopped because a quantity became NaN or diverged; the last good checkpoint is kept."""


def eval_checkpoint_path(run_dir: Path, iteration: int) -> Path:
    return run_dir / "checkpoints" / f"eval_{iteration:07d}.pt"


def list_eval_checkpoints(run_dir: str | Path) -> dict[int, Path]:
    """Evaluation checkpoints of a run by iteration."""
    folder = Path(run_dir) / "checkpoints"
    return {int(p.stem.split("_")[1]): p for p in sorted(folder.glob("eval_*.pt"))}


# ------------------------------------------------------------------------------------------- state <-> dict
def learner_state_dict(st: LearnerState) -> dict:
    """Plain tensors only (``torch.load(weights_only=True)`` safe)."""
    return {
        "encoder": pathway.state_dict(st.encoder),
        "nac": {f.name: getattr(st.nac, f.name) for f in fields(NacState)},
        "visual_norm": {f.name: getattr(st.visual_norm, f.name) for f in fields(feat.NormState)},
        "proprio_norm": {f.name: getattr(st.proprio_norm, f.name) for f in fields(feat.NormState)},
        "features_prev": st.features_prev,
        "psi_prev": st.psi_prev,
        "has_prev": st.has_prev,
        "policy_gen": st.policy_gen.get_state(),
    }


def load_learner_state(d: dict) -> LearnerState:
    gen = torch.Generator()
    gen.set_state(d["policy_gen"])
    return LearnerState(
        encoder=pathway.load_state(d["encoder"]),
        nac=NacState(**d["nac"]),
        visual_norm=feat.NormState(**d["visual_norm"]),
        proprio_norm=feat.NormState(**d["proprio_norm"]),
        features_prev=d["features_prev"],
        psi_prev=d["psi_prev"],
        has_prev=d["has_prev"],
        policy_gen=gen,
    )


# --------------------------------------------------------------------------------------------- run folder
def _write_meta(run_dir: Path, cfg: RunConfig) -> None:
    meta = {
        "pursuit_version": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "architecture": cfg.learner.encoder.architecture,
    }
    (run_dir / "meta.json").write_text(json.dumps(meta, indent=2))


def prepare_run(run_dir: str | Path, cfg: RunConfig | None, resume: bool) -> RunConfig:
    """Create (or, when resuming, check) the run folder and return the run's config."""
    run_dir = Path(run_dir)
    config_path = run_dir / "config.toml"
    if resume:
        if not config_path.exists():
            raise ConfigError(f"cannot resume {run_dir}: it holds no config.toml (not a pursuit run folder?)")
        return load_toml(RunConfig, config_path)
    if (run_dir / RESUME_FILE).exists() or list_eval_checkpoints(run_dir):
        raise ConfigError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out folder")
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    save_toml(cfg, config_path)
    _write_meta(run_dir, cfg)
    return cfg


def save_resume(run_dir: Path, cfg: RunConfig, world: World, learner: LearnerState, iteration: int) -> None:
    payload = {"iteration": iteration, "world": json.dumps(world.state()), "learner": learner_state_dict(learner),
               "config": to_dict(cfg)}
    save_checkpoint(run_dir / RESUME_FILE, payload, kind="resume", architecture=cfg.learner.encoder.architecture)


def save_eval(run_dir: Path, cfg: RunConfig, learner: LearnerState, iteration: int) -> None:
    payload = {"iteration": iteration, "learner": learner_state_dict(learner), "config": to_dict(cfg)}
    save_checkpoint(eval_checkpoint_path(run_dir, iteration), payload, kind="evaluation",
                    architecture=cfg.learner.encoder.architecture)


# ------------------------------------------------------------------------------------------------- train
def train(run_dir: str | Path, cfg: RunConfig | None = None, resume: bool = False, progress: bool = True,
          stop_at: int | None = None, on_window=None) -> Path:
    """Train (or continue) the run in ``run_dir``; returns the folder.

    ``stop_at`` stops before that iteration without any tidying up, as a killed process would (for tests).
    ``on_window(iteration)`` is called after each metrics window (progress displays).

    Raises:
        DivergenceError: a NaN or divergence; the last resume and evaluation checkpoints stay intact.
    """
    run_dir = Path(run_dir)
    cfg = prepare_run(run_dir, cfg, resume)
    tcfg = cfg.train
    torch.set_num_threads(tcfg.threads)
    world = World(cfg.world, seed=cfg.seed)
    learner = init_learner(cfg.learner, cfg.seed)
    start = 0
    if resume and (run_dir / RESUME_FILE).exists():
        data = load_checkpoint(run_dir / RESUME_FILE, kind="resume", architecture=cfg.learner.encoder.architecture)
        start = int(data["iteration"])
        world.load_state(json.loads(data["world"]))
        learner = load_learner_state(data["learner"])
        log.info("resuming %s at iteration %d", run_dir, start)
    sink = MetricsSink(run_dir, resume_iteration=start if resume else None)
    window = MetricWindow()
    step = world.observe()
    bar = _progress(progress, start, tcfg.iterations)
    t_window = time.perf_counter()
    try:
        for it in range(start, tcfg.iterations):
            if it == stop_at:
                return run_dir
            if it % tcfg.eval_every_it == 0:
                save_eval(run_dir, cfg, learner, it)
            windows, proprio, reset = observation_tensors([step])
            decision, learner = learner_step(cfg.learner, learner, windows, proprio, reset,
                                             act=it >= tcfg.controller_start_it)
            problem = check_finite(tcfg, learner, decision)
            if problem:
                raise DivergenceError(f"training stopped at iteration {it}: {problem}. The last good checkpoints "
                                      f"in {run_dir} are kept (resume from {RESUME_FILE} after changing settings).")
            window.add(**step_metrics(decision, [step], cfg.world.eye.velocity_limit_deg))
            step = world.step(decision.actions[0])
            done = it + 1
            if done % tcfg.log_every_it == 0:
                elapsed = time.perf_counter() - t_window
                row = window_row(window.means(), done, step.session_type, tcfg.log_every_it / max(elapsed, 1e-9))
                slow, learner = window_diagnostics(cfg.learner, learner)
                row.update(slow)
                sink.write(row)
                window.clear()
                t_window = time.perf_counter()
                _report(bar, row)
                if on_window is not None:
                    on_window(done)
            if done % tcfg.resume_every_it == 0 or done == tcfg.iterations:
                save_resume(run_dir, cfg, world, learner, done)
        save_eval(run_dir, cfg, learner, tcfg.iterations)  # the final state, whatever the checkpoint period
    finally:
        world.close()
        if bar is not None:
            bar.close()
    return run_dir


def _progress(enabled: bool, start: int, total: int):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, unit="it", dynamic_ncols=True, smoothing=0.05)


def _report(bar, row: dict) -> None:
    text = f"reward {row.get('reward', float('nan')):.3f} rmse {row.get('rmse', float('nan')):.2f}"
    if bar is None:
        log.info("it %d: %s (%.0f it/s)", row["iteration"], text, row["it_per_s"])
        return
    bar.update(row["iteration"] - bar.n)
    bar.set_postfix_str(text)
