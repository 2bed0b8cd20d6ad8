"""Experiments layer, per-run analyses: each reads a run's checkpoints, runs one test protocol with learning
switched off and writes its artifacts to ``RUN/analysis/`` (JSON for numbers, NPZ for traces). The figure
functions (:mod:`pursuit.reports.figures`) read only these artifacts.

An analysis whose artifact exists is skipped, so a study can be interrupted at any point.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from pursuit.config import from_dict
from pursuit.experiments.study import StudyConfig
from pursuit.learn.checkpoint import load_checkpoint
from pursuit.learn.evaluate import (
    CONDITIONS,
    TestCase,
    evaluated_learner,
    frozen_learner_config,
    reference_fit_config,
    reference_rmses,
    run_case,
    still_eye_rmse,
    test_cases,
)
from pursuit.learn.run import list_eval_checkpoints, load_learner_state
from pursuit.learn.run_config import RunConfig
from pursuit.rng import numpy_stream
from pursuit.world.robot import WRIST_LIMITS_DEG
from pursuit.world.scene import World


def analysis_dir(run_dir: Path) -> Path:
    path = Path(run_dir) / "analysis"
    path.mkdir(exist_ok=True)
    return path


def load_run_checkpoint(run_dir: Path, iteration: int | None = None, tested_actor: bool = True):
    """(RunConfig, LearnerState, iteration) of an evaluation checkpoint (default: the last), with the actor that
    evaluations test (:func:`pursuit.learn.evaluate.evaluated_learner`), or with ``tested_actor`` False the actor
    θ as it acted in training."""
    checkpoints = list_eval_checkpoints(run_dir)
    if not checkpoints:
        raise FileNotFoundError(f"{run_dir} holds no evaluation checkpoints (checkpoints/eval_*.pt)")
    it = max(checkpoints) if iteration is None else iteration
    data = load_checkpoint(checkpoints[it], kind="evaluation")
    cfg = from_dict(RunConfig, data["config"])
    learner = load_learner_state(data["learner"])
    return cfg, evaluated_learner(cfg.learner, learner) if tested_actor else learner, it


def _write_json(path: Path, payload: dict) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(payload, indent=1))
    tmp.replace(path)


# ------------------------------------------------------------------------------------ tracking RMSE
def evaluate_tracking(world: World, run_dir: Path, iteration: int, protocol, keep_traces: bool,
                      greedy_too: bool = False, references: bool = False, reference_epochs: int | None = None) -> dict:
    """RMSE per condition and trajectory of one checkpoint (sampled actions, as in training); with
    ``keep_traces`` also the gaze-on-palm points (Fig. 10) in ``RUN/analysis/gaze_<it>.npz`` and the fine fovea
    along the first trajectory (the tracking video) in ``frames_<it>.npz``; with ``references`` also the oracle's
    and the supervised actor's RMSE (:func:`pursuit.learn.evaluate.reference_rmses`, its actors fitted with
    ``reference_epochs`` passes, None: the default)."""
    cfg, learner, it = load_run_checkpoint(run_dir, iteration)
    frozen = frozen_learner_config(cfg.learner)
    cases = test_cases(protocol, world)
    out = {"iteration": it, "architecture": cfg.learner.encoder.architecture, "seed": cfg.seed,
           "protocol": {"n_trajectories": protocol.n_trajectories, "length_it": protocol.length_it,
                        "test_seed": protocol.test_seed},
           "still_eye": [still_eye_rmse(world, c) for c in cases]}
    traces, frames = {}, {}
    for condition in CONDITIONS:
        rows = [run_case(world, frozen, learner, c, condition, False, protocol.test_seed + i,
                         keep_frames=keep_traces and i == 0) for i, c in enumerate(cases)]
        out[condition] = [r["rmse"] for r in rows]
        if keep_traces:
            traces[condition] = np.stack([r["gaze_on_palm"] for r in rows]).astype(np.float32)
            frames[condition] = rows[0]["frames"]
    if greedy_too:
        out["vision_proprio_greedy"] = [run_case(world, frozen, learner, c, "vision_proprio", True, 0)["rmse"]
                                        for c in cases]
    if references:  # what is reachable on these trajectories (Fig. 6's reference lines)
        ref = reference_rmses(world, frozen, learner, protocol, cases, ("sampled", "greedy"),
                              scfg=reference_fit_config(protocol, reference_epochs))
        out.update(oracle=ref["oracle"]["per_trajectory"], supervised=ref["supervised/sampled"]["per_trajectory"],
                   supervised_greedy=ref["supervised/greedy"]["per_trajectory"], supervised_fit=ref["supervised_fit"],
                   supervised_proprio=ref["supervised_proprio/sampled"]["per_trajectory"],
                   distilled_proprio=ref["distilled_proprio/sampled"]["per_trajectory"])
    if keep_traces:
        np.savez_compressed(analysis_dir(run_dir) / f"gaze_{it:07d}.npz", **traces)
        np.savez_compressed(analysis_dir(run_dir) / f"frames_{it:07d}.npz", **frames)
    return out


def analyse_run(run_dir: Path, study: StudyConfig, on_stage: Callable[[str], None] = lambda name: None) -> dict:
    """Every analysis of one trained run that has no artifact yet; returns the small summary (JSON-able)."""
    run_dir = Path(run_dir)
    adir = analysis_dir(run_dir)
    checkpoints = sorted(list_eval_checkpoints(run_dir))
    final_it = checkpoints[-1]
    todo = [(f"evaluate {it}", adir / f"tracking_{it:07d}.json", it) for it in checkpoints]
    todo += [(name, adir / f"{name}.json", name) for name in EXTRA_ANALYSES]
    todo = [t for t in todo if not t[1].exists() and not t[1].with_suffix(".skip").exists()]
    if not todo:
        return {"run": run_dir.name, "final_iteration": final_it}
    cfg, _, _ = load_run_checkpoint(run_dir)
    world = World(cfg.world, seed=cfg.seed)
    try:
        for stage, path, what in todo:
            on_stage(stage)
            if isinstance(what, int):  # a tracking evaluation of checkpoint `what`
                protocol = study.final if what == final_it else study.curve
                final = what == final_it
                result = evaluate_tracking(world, run_dir, what, protocol, keep_traces=final,
                                           greedy_too=final and study.final_greedy, references=final,
                                           reference_epochs=study.reference_epochs)
            else:
                result = EXTRA_ANALYSES[what](world, run_dir, study)
            if result is None:  # the analysis does not apply to this architecture
                path.with_suffix(".skip").touch()
            else:
                _write_json(path, result)
    finally:
        world.close()
    return {"run": run_dir.name, "final_iteration": final_it}


# ------------------------------------------------------------------------------- frequency response
def frequency_response(world: World, run_dir: Path, study: StudyConfig) -> dict:
    """Figs. 8–9: gain and phase per condition and frequency (final checkpoint); traces to ``frequency.npz``."""
    from pursuit.experiments.frequency import response, sinusoid_arm_trajectory

    fcfg = study.frequency
    cfg, learner, it = load_run_checkpoint(run_dir)
    frozen = frozen_learner_config(cfg.learner)
    texture = world.textures.sample(numpy_stream(study.final.test_seed, "eval.frequency"))
    home = np.asarray(world.cfg.robot.home_arm_deg, float)
    out, traces = {"iteration": it, "frequencies_hz": list(fcfg.frequencies_hz), "amplitude_deg": fcfg.amplitude_deg,
                   "period_s": fcfg.period_s}, {}
    for f_hz in fcfg.frequencies_hz:
        per_sample = f_hz * fcfg.period_s
        n = int(round(fcfg.cycles / per_sample)) + 1
        arm = sinusoid_arm_trajectory(world.kin, home, fcfg.amplitude_deg, per_sample, n)
        case = TestCase(arm, texture, fcfg.distance_m)
        for condition in CONDITIONS:
            row = run_case(world, frozen, learner, case, condition, False, study.final.test_seed)
            out[f"{condition}/{f_hz:g}"] = response(row["target"], row["eye"], per_sample)
            traces[f"{condition}/{f_hz:g}/eye"] = row["eye"]
            traces[f"{condition}/{f_hz:g}/target"] = row["target"]
    np.savez_compressed(analysis_dir(run_dir) / "frequency.npz", **traces)
    return out


# ------------------------------------------------------------------------------ prediction accuracy
def prediction_accuracy(world: World, run_dir: Path, study: StudyConfig) -> dict | None:
    """Fig. 4C,D: mean cos(p̂, p) per (scale, node) while the eye and the arm move independently (eye velocity
    N(0, sd²) per sample, a saccade back to the palm when the gaze leaves it), beside the identity predictor's
    cos(p(t−1), p), and the spatial frequency of a Gabor fitted to each stage-1 basis vector."""
    import torch

    from pursuit.encoder import features as feat
    from pursuit.encoder import gassom as gs
    from pursuit.encoder import predictor as pred
    from pursuit.encoder.patches import extract_patches
    from pursuit.experiments.gabor import fit_bases
    from pursuit.learn.loop import observation_tensors
    from pursuit.world.eye import NO_OP
    from pursuit.world.trajectory import babble_trajectory

    cfg, learner, it = load_run_checkpoint(run_dir)
    if cfg.learner.encoder.architecture != "predictive":
        return None
    pcfg = study.prediction
    rng = numpy_stream(study.final.test_seed, "eval.prediction")
    arm = babble_trajectory(world.cfg.babble, rng, pcfg.iterations)
    step = world.start_test(arm, world.textures.sample(rng), float(rng.uniform(*world.cfg.plane.distance_range_m)))
    norm_cfg = replace(cfg.learner.proprio_norm, learn=False)
    enc = learner.encoder
    sd = np.asarray(pcfg.eye_velocity_sd_deg)
    sum_hat = sum_id = None
    n_valid = saccades = 0
    p_prev = None
    with torch.no_grad():
        for _ in range(pcfg.iterations - 1):
            windows, proprio, _ = observation_tensors([step])
            _, u, _ = feat.proprio_features(norm_cfg, learner.proprio_norm, proprio)
            p = gs.project(enc.stage1, extract_patches(windows, cfg.learner.encoder.patch_eps))  # (1,S,P,N,2)
            if p_prev is not None:
                p_hat = pred.predict(enc.predictor, p_prev, u)
                c_hat, c_id = pred.cosine(p_hat, p).mean(dim=(0, 2)), pred.cosine(p_prev, p).mean(dim=(0, 2))
                sum_hat = c_hat if sum_hat is None else sum_hat + c_hat
                sum_id = c_id if sum_id is None else sum_id + c_id
                n_valid += 1
            p_prev = p
            gaze = step.gaze_on_palm_m
            if not np.all(np.isfinite(gaze)) or float(np.hypot(*gaze)) > pcfg.saccade_radius_m:
                step, saccades = world.saccade_to_target(), saccades + 1
                p_prev = None  # the jump is no self-motion to predict
                continue
            world.set_eye_velocity(rng.normal(0.0, sd))
            step = world.step(np.full(2, NO_OP))
    world.end_test()
    bases = enc.stage1.bases  # (S,N,D,2)
    fits = [fit_bases(bases[s, :pcfg.gabor_nodes, :, 0].numpy()) for s in range(bases.shape[0])]
    return {"iteration": it, "iterations": pcfg.iterations, "valid_steps": n_valid, "saccades": saccades,
            "cos_predicted": (sum_hat / max(n_valid, 1)).tolist(), "cos_identity": (sum_id / max(n_valid, 1)).tolist(),
            "gabor_freq_cyc_per_px": [f["freq_cyc_per_px"].tolist() for f in fits],
            "gabor_r2": [f["r2"].tolist() for f in fits]}


# ---------------------------------------------------------------------------------- stage-2 tuning
def stage2_tuning(world: World, run_dir: Path, study: StudyConfig) -> dict | None:
    """Fig. 5: preferred velocity and orientation of every stage-2 node to drifting gratings, both scales."""
    from pursuit.experiments.tuning import grating_responses, grating_tuning

    cfg, learner, it = load_run_checkpoint(run_dir)
    if cfg.learner.encoder.architecture == "sparse_coding":
        return None
    responses = grating_responses(cfg, learner, study.gratings)
    out = {"iteration": it, "architecture": cfg.learner.encoder.architecture}
    for scale in ("fine", "coarse"):
        res = grating_tuning(cfg, learner, scale, study.gratings, responses=responses)
        out[scale] = {"summary": res["summary"], "phase": res["phase"],
                      "velocities_deg": res["velocities_deg"].tolist(),
                      "orientations_deg": res["orientations_deg"].tolist(),
                      "velocity_deg": res["prefs"]["velocity_deg"].tolist(),
                      "orientation_deg": res["prefs"]["orientation_deg"].tolist()}
    return out


# ----------------------------------------------------------------------------- appearance robustness
def appearance(world: World, run_dir: Path, study: StudyConfig) -> dict:
    """The wrist moves sinusoidally (prosup, pitch, yaw) on the final test trajectories, which changes what the
    hand looks like; the model is not told. Reports RMSE and the fraction of samples with the gaze within
    ``on_hand_radius_m`` of the palm centre, per condition, beside the same trajectories with the wrist fixed."""
    acfg = study.appearance
    cfg, learner, it = load_run_checkpoint(run_dir)
    frozen = frozen_learner_config(cfg.learner)
    base = np.asarray(world.cfg.robot.wrist_deg, float)
    out = {"iteration": it, "amplitude_deg": list(acfg.amplitude_deg), "frequency_hz": acfg.frequency_hz,
           "on_hand_radius_m": acfg.on_hand_radius_m}
    cases = []
    for case in test_cases(study.final, world)[:acfg.n_trajectories]:
        t = np.arange(len(case.arm_deg))[:, None]
        phase = np.array([0.0, 2.1, 4.2])  # the three joints out of step
        omega = 2 * np.pi * acfg.frequency_hz * study.frequency.period_s  # rad/sample
        wrist = base + np.asarray(acfg.amplitude_deg) * np.sin(omega * t + phase)
        wrist = np.clip(wrist, *np.asarray(WRIST_LIMITS_DEG).T)
        cases.append(replace(case, wrist_deg=wrist))
    fixed = np.load(analysis_dir(run_dir) / f"gaze_{it:07d}.npz")
    for condition in CONDITIONS:
        rows = [run_case(world, frozen, learner, c, condition, False, study.final.test_seed + i)
                for i, c in enumerate(cases)]
        out[condition] = {"rmse": [r["rmse"] for r in rows],
                          "on_hand": [on_hand_fraction(r["gaze_on_palm"], acfg.on_hand_radius_m) for r in rows],
                          "on_hand_fixed_wrist": [on_hand_fraction(g, acfg.on_hand_radius_m)
                                                  for g in fixed[condition][:len(cases)]]}
    return out


def on_hand_fraction(gaze_on_palm: np.ndarray, radius_m: float) -> float:
    """Fraction of samples (T,2) m whose gaze point lies within ``radius_m`` of the palm centre (NaN: off)."""
    dist = np.hypot(gaze_on_palm[:, 0], gaze_on_palm[:, 1])
    return float(np.mean(np.nan_to_num(dist, nan=np.inf) <= radius_m))


#: name -> fn(world, run_dir, study) returning the artifact (or None when it does not apply to the run)
EXTRA_ANALYSES: dict[str, Callable] = {
    "frequency": frequency_response,
    "prediction": prediction_accuracy,
    "tuning": stage2_tuning,
    "appearance": appearance,
}
