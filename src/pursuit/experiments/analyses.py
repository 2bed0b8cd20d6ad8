"""Experiments layer, per-run analyses: each reads a run's checkpoints, runs one test protocol with learning
switched off and writes its artifacts to ``RUN/analysis/`` (JSON for numbers, NPZ for traces). The figure
functions (:mod:`pursuit.reports.figures`) read only these artifacts.

An analysis whose artifact exists is skipped, so a study can be interrupted at any point.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pursuit.config import from_dict
from pursuit.experiments.study import StudyConfig
from pursuit.learn.checkpoint import load_checkpoint
from pursuit.learn.evaluate import CONDITIONS, frozen_learner_config, run_case, still_eye_rmse, test_cases
from pursuit.learn.run import list_eval_checkpoints, load_learner_state
from pursuit.settings import RunConfig
from pursuit.world.scene import World


def analysis_dir(run_dir: Path) -> Path:
    path = Path(run_dir) / "analysis"
    path.mkdir(exist_ok=True)
    return path


def load_run_checkpoint(run_dir: Path, iteration: int | None = None):
    """(RunConfig, LearnerState, iteration) of an evaluation checkpoint (default: the last)."""
    checkpoints = list_eval_checkpoints(run_dir)
    if not checkpoints:
        raise FileNotFoundError(f"{run_dir} holds no evaluation checkpoints (checkpoints/eval_*.pt)")
    it = max(checkpoints) if iteration is None else iteration
    data = load_checkpoint(checkpoints[it], kind="evaluation")
    return from_dict(RunConfig, data["config"]), load_learner_state(data["learner"]), it


def _write_json(path: Path, payload: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(payload, indent=1))
    tmp.replace(path)


# ------------------------------------------------------------------------------------ tracking RMSE
def evaluate_tracking(world: World, run_dir: Path, iteration: int, protocol, keep_traces: bool) -> dict:
    """RMSE per condition and trajectory of one checkpoint (sampled actions, as in training); with
    ``keep_traces`` also the gaze-on-palm points (Fig. 10) in ``RUN/analysis/gaze_<it>.npz``."""
    cfg, learner, it = load_run_checkpoint(run_dir, iteration)
    frozen = frozen_learner_config(cfg.learner)
    cases = test_cases(protocol, world)
    out = {"iteration": it, "architecture": cfg.learner.encoder.architecture, "seed": cfg.seed,
           "protocol": {"n_trajectories": protocol.n_trajectories, "length_it": protocol.length_it,
                        "test_seed": protocol.test_seed},
           "still_eye": [still_eye_rmse(world, c) for c in cases]}
    traces = {}
    for condition in CONDITIONS:
        rows = [run_case(world, frozen, learner, c, condition, False, protocol.test_seed + i)
                for i, c in enumerate(cases)]
        out[condition] = [r["rmse"] for r in rows]
        if keep_traces:
            traces[condition] = np.stack([r["gaze_on_palm"] for r in rows]).astype(np.float32)
    if keep_traces:
        np.savez_compressed(analysis_dir(run_dir) / f"gaze_{it:07d}.npz", **traces)
    return out


def analyse_run(run_dir: Path, study: StudyConfig, on_stage: Callable[[str], None] = lambda name: None) -> dict:
    """Every analysis of one trained run that has no artifact yet; returns the small summary (JSON-able)."""
    run_dir = Path(run_dir)
    adir = analysis_dir(run_dir)
    cfg, _, final_it = load_run_checkpoint(run_dir)
    world = World(cfg.world, seed=cfg.seed)
    try:
        for it in sorted(list_eval_checkpoints(run_dir)):
            is_final = it == final_it
            path = adir / (f"tracking_{it:07d}.json")
            if not path.exists():
                on_stage(f"evaluate {it}")
                protocol = study.final if is_final else study.curve
                _write_json(path, evaluate_tracking(world, run_dir, it, protocol, keep_traces=is_final))
        for name, fn in EXTRA_ANALYSES.items():
            path = adir / f"{name}.json"
            if not path.exists() and fn is not None:
                on_stage(name)
                result = fn(world, run_dir, study)
                if result is not None:
                    _write_json(path, result)
    finally:
        world.close()
    return {"run": run_dir.name, "final_iteration": final_it}


#: name -> fn(world, run_dir, study) returning the artifact (or None when it does not apply to the run)
EXTRA_ANALYSES: dict[str, Callable | None] = {}
