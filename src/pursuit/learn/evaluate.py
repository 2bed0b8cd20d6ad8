"""Learn layer, evaluation (paper, "Learning the Eye Motor Controller"; docs/model.md §9.1): tracking RMSE on
fixed test trajectories, with no learning, in three conditions:

* ``vision_proprio``: normal inputs;
* ``vision``: the arm's proprioception is replaced by the parked pose of session type 1 with zero velocity and
  acceleration (in φ_p and in the predictor input); the eye's own proprioception stays real;
* ``proprio``: φ_v is replaced by its expected value over time, which the frozen running z-score maps to 0.

Each test trajectory starts with the eye at zero velocity and its gaze through the palm centre. RMSE is between
the target eye velocity (the change of the direction to the palm centre) and the actual eye velocity, over
both axes. References measured the same way: an eye that never moves, and the untrained model (iteration 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from pursuit.config import Validated, param
from pursuit.control.dark import dark_forward, distillation_kl
from pursuit.control.nac import evaluated_theta
from pursuit.control.policy import actor_forward, entropy
from pursuit.encoder import features as feat
from pursuit.learn.checkpoint import load_checkpoint
from pursuit.learn.loop import (
    ACCELERATIONS,
    LearnerConfig,
    LearnerState,
    learner_step,
    observation_tensors,
)
from pursuit.learn.metrics import closed_loop_gain
from pursuit.learn.references import (
    SupervisedConfig,
    fit_supervised_actor,
    oracle_actions,
    policy_probs,
    record,
    vision_only_readings,
    with_actor,
)
from pursuit.rng import derived_seed, numpy_stream, torch_stream
from pursuit.world.scene import World
from pursuit.world.trajectory import babble_trajectory

CONDITIONS = ("vision_proprio", "vision", "proprio")


@dataclass(frozen=True, kw_only=True)
class EvalConfig(Validated):
    """The test protocol (paper: 10 trajectories of 1,000 iterations)."""

    n_trajectories: int = param(10, low=1, doc="test trajectories")
    length_it: int = param(1000, low=2, doc="iterations per trajectory")
    test_seed: int = param(2018, low=0, doc="seed of the test trajectories, textures and action sampling")
    sampling_draw: int = param(0, low=0, doc="another draw of the sampled actions on the same trajectories (0: the "
                               "protocol's own): repeated draws measure how much of a sampled RMSE is chance")
    online_actor: bool = param(False, doc="test θ, the actor as it acted in training, instead of its moving average "
                               "θ̄ (runs with controller.actor_average_half_life > 0; the same actor otherwise)")
    shared_actor_in_the_dark: bool = param(False, doc="test proprioception alone with Eq. 10's shared actor even where "
                                           "the run learnt a policy for the dark (controller.dark_policy_step > 0)")
    vision_reference: bool = param(False, doc="the references also fit the supervised actor to the vision-only "
                                   "test's inputs (the arm read as parked) and test it there: the limit of vision alone")


@dataclass(frozen=True)
class TestCase:
    """One fixed test trajectory: arm (T, 4) deg, texture index, plane distance (m) and, in appearance tests,
    a wrist trajectory (T, 3) deg (None: the fixed wrist of training)."""

    arm_deg: np.ndarray
    texture_index: int
    distance_m: float
    wrist_deg: np.ndarray | None = None


def test_cases(cfg: EvalConfig, world: World) -> list[TestCase]:
    """The fixed test set, generated like the training trajectories from ``cfg.test_seed``."""
    rng = numpy_stream(cfg.test_seed, "eval.cases")
    low, high = world.cfg.plane.distance_range_m
    cases = []
    for _ in range(cfg.n_trajectories):
        arm = babble_trajectory(world.cfg.babble, rng, cfg.length_it)
        cases.append(TestCase(arm, world.textures.sample(rng), float(rng.uniform(low, high))))
    return cases


def frozen_learner_config(cfg: LearnerConfig) -> LearnerConfig:
    """The same learner with every online update switched off (test time)."""
    enc = cfg.encoder
    enc = replace(enc, predictor=replace(enc.predictor, learn=False), stage2=replace(enc.stage2, learn=False),
                  sparse=replace(enc.sparse, learn=False))
    return replace(cfg, encoder=enc)


def run_case(world: World, cfg: LearnerConfig, learner: LearnerState, case: TestCase, condition: str,
             greedy: bool, policy_seed: int, still_eye: bool = False, keep_frames: bool = False,
             oracle: bool = False) -> dict:
    """Track one test trajectory; returns the RMSE and the traces (deg/sample, m), and with ``keep_frames`` the
    fine fovea at every step as ``frames`` (T, 55, 55) uint8. ``oracle`` drives the eye with the oracle's action
    (:func:`pursuit.learn.references.oracle_actions`) instead of the learner's. When the learner acts, the traces
    include ``expected`` (T, 2), the policy's expected acceleration (deg/sample²), ``ideal`` (T, 2), the slip
    just seen (deg/sample), from which :func:`controller_summary` measures the gain as training does, and
    ``logit_sd`` (T, 2), the logit SD that the visual and the proprioceptive pathway contribute, and ``entropy``
    (T, 2), the policy's entropy per axis (nats). For a run with a policy for the dark, also ``dark_kl`` (T,), the
    teacher's KL from θ_D (nats) on the states this test reaches, the teacher being the tested actor on the real
    φ̃_v as in training (control/dark.py), whoever acts."""
    learner = replace(learner, policy_gens=(torch_stream(policy_seed, "eval.policy"),))
    step = world.start_test(case.arm_deg, case.texture_index, case.distance_m, case.wrist_deg)
    target, eye, gaze, frames, expected, ideal, logit_sd, entropies, dark_kl = [], [], [], [], [], [], [], [], []
    for _ in range(len(case.arm_deg) - 1):
        if keep_frames:
            frames.append(np.clip(step.fine * 255 + 0.5, 0, 255).astype(np.uint8))
        windows, proprio, reset = observation_tensors([step])
        if condition == "vision":
            proprio = vision_only_readings(world, proprio)
        if oracle:
            step = world.step(oracle_actions(step))
        else:
            decision, learner = learner_step(cfg, learner, windows, proprio, reset, learn=False, act=not still_eye,
                                             greedy=greedy, visual_off=condition == "proprio")
            if not still_eye:
                expected.append((decision.probs[0].double().cpu().numpy() * ACCELERATIONS).sum(-1))
                ideal.append(step.foveated_slip_deg())
                logit_sd.append([float(decision.diagnostics[f"logit_sd_{k}"][0]) for k in ("visual", "proprio")])
                entropies.append(entropy(decision.probs[:1].cpu())[0].numpy())
                if cfg.controller.dark_policy_step > 0:
                    dark_kl.append(_teacher_kl(cfg, learner, decision.phi_v))
            step = world.step(decision.actions[0])
        target.append(step.target_velocity_deg)
        eye.append(step.eye_velocity_deg)
        gaze.append(step.gaze_on_palm_m)
    world.end_test()
    target, eye = np.asarray(target), np.asarray(eye)
    out = {"rmse": float(np.sqrt(np.mean((target - eye) ** 2))), "target": target, "eye": eye,
           "gaze_on_palm": np.asarray(gaze)}
    if expected:
        out["expected"], out["ideal"], out["logit_sd"] = np.asarray(expected), np.asarray(ideal), np.asarray(logit_sd)
        out["entropy"] = np.asarray(entropies)
    if dark_kl:
        out["dark_kl"] = np.asarray(dark_kl)
    if keep_frames:
        out["frames"] = np.stack(frames)
    return out


def _teacher_kl(cfg: LearnerConfig, learner: LearnerState, phi_v_raw: Tensor) -> float:
    """KL(teacher ‖ θ_D) (nats) at the step just taken: the tested actor on the normalised real φ_v, and θ_D on the
    same proprioceptive features (``learner`` after the step; no learning happens in a test)."""
    phi_p = learner.features_prev[:, cfg.controller.actor.n_visual:]
    phi_v = feat.normalise(cfg.visual_norm, learner.visual_norm, phi_v_raw)
    teacher = actor_forward(cfg.controller.actor, learner.nac.theta, phi_v, phi_p).probs
    return float(distillation_kl(teacher, dark_forward(cfg.controller, learner.nac, phi_p).probs)[0])


def controller_summary(rows: list[dict]) -> dict[str, float]:
    """Closed-loop gain and correlation per axis over the traces of :func:`run_case` (pooled over trajectories):
    the slope of the policy's expected acceleration on the ideal one, as training logs it
    (:func:`pursuit.learn.metrics.closed_loop_gain`), and the mean logit SD of each pathway (``logit_sd_visual``,
    ``logit_sd_proprio``), and with it the mean policy entropy (``entropy``, nats per axis); empty when no learner
    acted.

    Beside it, the split of the expected acceleration into feedback and feedforward (``gain_feedback_<axis>``,
    ``gain_feedforward_<axis>``): the coefficients of a joint least-squares fit on the slip just seen and on the
    hand's acceleration over the step that the action acts on (the change of the target velocity). The ideal
    acceleration is their sum, so pursuit has 1 and 1; an eye that anticipates the hand and leaves little slip can
    have a low slip gain and a high feedforward one (docs/controller.md, "Diagnostics")."""
    if not rows or "expected" not in rows[0]:
        return {}
    expected, ideal = (np.concatenate([r[k] for r in rows]) for k in ("expected", "ideal"))
    logit_sd = np.concatenate([r["logit_sd"] for r in rows]).mean(0)
    out = {"logit_sd_visual": float(logit_sd[0]), "logit_sd_proprio": float(logit_sd[1])}
    if "entropy" in rows[0]:
        out["entropy"] = float(np.concatenate([r["entropy"] for r in rows]).mean())
    if "dark_kl" in rows[0]:  # the student's distance from its teacher on this test's states (docs/controller.md)
        out["dark_teacher_kl"] = float(np.concatenate([r["dark_kl"] for r in rows]).mean())
    for axis, name in enumerate(("pan", "tilt")):
        e, i = expected[:, axis], ideal[:, axis]
        moments = {"ideal": i.mean(), "expected": e.mean(), "ideal_sq": (i * i).mean(), "expected_sq": (e * e).mean(),
                   "cross": (i * e).mean()}
        out.update(closed_loop_gain({k: float(v) for k, v in moments.items()}, name))
    out.update(_feedback_and_feedforward(rows))
    return out


def _feedback_and_feedforward(rows: list[dict]) -> dict[str, float]:
    """Per axis, the joint least-squares coefficients of the expected acceleration on the slip just seen and on the
    hand's acceleration over the next step (``target[t] − target[t−1]``: ``target`` holds the target velocity after
    each action), pooled over the trajectories' steps 1..T−1; left out where the two regressors are degenerate."""
    expected = np.concatenate([r["expected"][1:] for r in rows])
    ideal = np.concatenate([r["ideal"][1:] for r in rows])
    hand_acc = np.concatenate([np.diff(r["target"], axis=0) for r in rows])
    out = {}
    for axis, name in enumerate(("pan", "tilt")):
        x = np.stack([ideal[:, axis], hand_acc[:, axis]], axis=1)
        x = x - x.mean(0)
        if len(x) < 3 or np.linalg.cond(x.T @ x) > 1e12:
            continue
        (feedback, feedforward), *_ = np.linalg.lstsq(x, expected[:, axis] - expected[:, axis].mean(), rcond=None)
        out[f"gain_feedback_{name}"], out[f"gain_feedforward_{name}"] = float(feedback), float(feedforward)
    return out


def still_eye_rmse(world: World, case: TestCase) -> float:
    """RMSE of an eye that never moves on ``case``: the target velocity's RMS, from kinematics alone (it is what
    :func:`run_case` with ``still_eye=True`` measures, without rendering)."""
    target = world.kin.gaze_angles_to_point(world.kin.palm_center(np.asarray(case.arm_deg, float), case.wrist_deg))
    return float(np.sqrt(np.mean(np.diff(target, axis=0) ** 2)))


def evaluated_learner(cfg: LearnerConfig, learner: LearnerState) -> LearnerState:
    """The learner that evaluations test: its actor is :func:`pursuit.control.nac.evaluated_theta` (the moving
    average of θ when ``controller.actor_average_half_life`` > 0, else θ)."""
    return replace(learner, nac=replace(learner.nac, theta=evaluated_theta(cfg.controller, learner.nac)))


def evaluate_learner(world: World, cfg: LearnerConfig, learner: LearnerState, ecfg: EvalConfig,
                     modes: tuple[str, ...] = ("sampled", "greedy"), progress=None, references: bool = False,
                     conditions: tuple[str, ...] = CONDITIONS) -> dict:
    """RMSE per condition and action-selection mode, mean and per trajectory; with ``references`` also the oracle
    and the supervised actors (V+P, and proprioception alone) and the distilled one (proprioception alone), in
    every mode, on the same trajectories
    (:mod:`pursuit.learn.references`)."""
    if ecfg.shared_actor_in_the_dark:  # the test as if the run had no policy for the dark (control/dark.py)
        cfg = without_dark_policy(cfg)
    frozen = frozen_learner_config(cfg)
    learner = learner if ecfg.online_actor else evaluated_learner(cfg, learner)
    cases = test_cases(ecfg, world)
    out: dict = {}
    if references:
        out.update(reference_rmses(world, frozen, learner, ecfg, cases, modes, progress))
    for mode in modes:
        for condition in conditions:
            out[f"{condition}/{mode}"] = _tracked(world, frozen, learner, cases, condition, mode, ecfg, progress,
                                                  f"{condition}/{mode}")
    out["still_eye"] = _summary([still_eye_rmse(world, c) for c in cases])
    if "proprio" in conditions:  # which network the proprioception-only test drove (control/dark.py)
        out["proprio_actor"] = "dark_policy" if cfg.controller.dark_policy_step > 0 else "shared_eq10"
    return out


def without_dark_policy(cfg: LearnerConfig) -> LearnerConfig:
    """``cfg`` without a policy for the dark (control/dark.py): Eq. 10's shared actor θ acts in every condition."""
    return replace(cfg, controller=replace(cfg.controller, dark_policy_step=0.0, dark_policy_drives_blind=False,
                                           blind_off_policy_clip=0.0))


def reference_rmses(world: World, frozen: LearnerConfig, learner: LearnerState, ecfg: EvalConfig, cases: list,
                    modes: tuple[str, ...], progress=None, scfg: SupervisedConfig | None = None) -> dict:
    """The oracle's RMSE and the supervised and distilled actors' (fitted on trajectories of their own seed) on
    ``cases`` (:mod:`pursuit.learn.references`). By default their data are min(6, n) trajectories as long as the
    test's (6 × 1,000 for the paper's)."""
    scfg = scfg or reference_fit_config(ecfg)
    out = {"oracle": _summary([run_case(world, frozen, learner, c, "vision_proprio", False, 0, oracle=True)["rmse"]
                               for c in cases])}
    if progress:
        progress("oracle", out["oracle"])
    train_cases = test_cases(replace(ecfg, n_trajectories=scfg.n_trajectories, length_it=scfg.length_it,
                                     test_seed=scfg.seed), world)
    data = record(world, frozen, learner, train_cases, scfg.explore, scfg.seed)
    # the same fit on the same samples with φ̃_v := 0 is the limit of proprioception alone for this actor; fitted to
    # the tested actor's sighted probabilities instead, what a dark policy could learn from the robot's own behaviour
    blind = replace(data, phi_v=torch.zeros_like(data.phi_v))
    sighted = policy_probs(frozen.controller.actor, learner.nac.theta, data)
    shared = without_dark_policy(frozen)  # a fitted actor is θ; a run's θ_D must not stand in for it in the dark
    fits = [("supervised", data, "vision_proprio", None), ("supervised_proprio", blind, "proprio", None),
            ("distilled_proprio", blind, "proprio", sighted)]
    if ecfg.vision_reference:  # recorded as the V test runs: the same trajectories with the arm read as parked
        parked = record(world, frozen, learner, train_cases, scfg.explore, scfg.seed, arm_parked=True)
        fits.append(("supervised_vision", parked, "vision", None))
    for name, samples, condition, soft in fits:
        theta, out[f"{name}_fit"] = fit_supervised_actor(frozen.controller.actor, samples, scfg, soft)
        supervised = with_actor(learner, theta)
        for mode in modes:
            out[f"{name}/{mode}"] = _tracked(world, shared, supervised, cases, condition, mode, ecfg, progress,
                                             f"{name}/{mode}")
    return out


def reference_fit_config(ecfg: EvalConfig, epochs: int | None = None) -> SupervisedConfig:
    """How :func:`reference_rmses` fits its actors by default for the protocol ``ecfg``: min(6, n) recorded
    trajectories as long as the test's, and ``epochs`` passes of Adam (None: SupervisedConfig's 200)."""
    scfg = SupervisedConfig(n_trajectories=min(6, ecfg.n_trajectories), length_it=ecfg.length_it)
    return scfg if epochs is None else replace(scfg, epochs=epochs)


def _policy_seed(ecfg: EvalConfig, trajectory: int) -> int:
    """test_seed + i for the protocol's draw; an independent seed of (test_seed, i, draw) for the others."""
    if ecfg.sampling_draw == 0:
        return ecfg.test_seed + trajectory
    return derived_seed(ecfg.test_seed, trajectory, ecfg.sampling_draw)


def _tracked(world: World, frozen: LearnerConfig, learner: LearnerState, cases: list, condition: str, mode: str,
             ecfg: EvalConfig, progress, name: str) -> dict:
    """RMSE summary of ``learner`` on every case in one condition and mode (trajectory i samples with the policy
    seed of :func:`_policy_seed`) with its gains and logit SDs (:func:`controller_summary`), reported to ``progress``
    as ``name``."""
    rows = [run_case(world, frozen, learner, c, condition, mode == "greedy", _policy_seed(ecfg, i))
            for i, c in enumerate(cases)]
    summary = {**_summary([r["rmse"] for r in rows]), **controller_summary(rows)}
    if progress:
        progress(name, summary)
    return summary


def _summary(values: list[float]) -> dict:
    arr = np.asarray(values)
    sem = float(arr.std(ddof=1) / math.sqrt(len(arr))) if len(arr) > 1 else float("nan")
    return {"mean": float(arr.mean()), "sem": sem, "per_trajectory": [float(v) for v in arr]}


def check_evaluation_checkpoint(path: str | Path, expected) -> dict:
    """Load an evaluation checkpoint of the run whose config (a RunConfig) is ``expected``, with the checks
    ``train --resume`` makes (kind, format version, architecture, the same settings); returns its contents.

    Raises:
        CheckpointError: it is unreadable, of another kind or architecture, or from a run with other settings.
    """
    from pursuit.learn.run import check_same_run

    data = load_checkpoint(path, kind="evaluation", architecture=expected.learner.encoder.architecture)
    check_same_run(Path(path), data, expected)
    return data


def evaluate_checkpoint(path: str | Path, world: World, ecfg: EvalConfig, progress=None,
                        modes: tuple[str, ...] = ("sampled", "greedy"), references: bool = False,
                        conditions: tuple[str, ...] = CONDITIONS) -> dict:
    """Load an evaluation checkpoint and evaluate it (see :func:`evaluate_learner`). Whether it belongs to its run
    folder is :func:`check_evaluation_checkpoint`'s question (``pursuit evaluate`` asks it before the world's set-up).
    """
    from pursuit.config import from_dict
    from pursuit.learn.run import load_learner_state
    from pursuit.learn.run_config import RunConfig

    data = load_checkpoint(path, kind="evaluation")
    cfg = from_dict(RunConfig, data["config"])
    learner = load_learner_state(data["learner"])
    return {"iteration": int(data["iteration"]),
            **evaluate_learner(world, cfg.learner, learner, ecfg, modes=modes, progress=progress,
                               references=references, conditions=conditions)}
