"""Learn layer, runs: a training run is a folder holding the resolved config, metrics, evaluation checkpoints
(every 80,000 iterations and at 0, for Fig. 6) and the latest resume checkpoint. A killed run continues from its
last resume checkpoint exactly as if it had not stopped.

:func:`train_trials` trains several independent trials (seeds) in one process, their learners batched along the
leading dimension; each trial still writes its own run folder, identical to training it alone with :func:`train`.
"""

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
from pursuit.config import ConfigError, differing_keys, from_dict, load_toml, save_toml, to_dict
from pursuit.control.nac import NacState
from pursuit.encoder import features as feat
from pursuit.encoder import pathway
from pursuit.learn.checkpoint import CheckpointError, UnreadableCheckpoint, load_checkpoint, save_checkpoint
from pursuit.learn.loop import (
    LearnerState,
    check_finite,
    init_learner,
    learner_step,
    observation_tensors,
    resolve_device,
    select_learner,
    stack_learners,
    step_metrics,
    to_device,
    window_diagnostics,
    window_row,
)
from pursuit.learn.metrics import MetricsSink, MetricWindow
from pursuit.learn.run_config import RunConfig
from pursuit.learn.run_folder import hold_run_folders, remove_orphan_temporaries, removed_on_failure
from pursuit.learn.stopping import StopFlag, TrainingStopped, stop_on_signals
from pursuit.world.scene import World

log = logging.getLogger(__name__)
RESUME_FILE = "resume.pt"
PREVIOUS_RESUME_FILE = "resume.previous.pt"  # the one before: the fallback if resume.pt cannot be read
TIMING_KEYS = ("it_per_s", "learner_ms", "world_ms")  # metrics that measure this machine, not the run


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
    """Plain tensors only (``torch.load(weights_only=True)`` safe). The policy streams are stacked (B, L)."""
    return {
        "encoder": pathway.state_dict(st.encoder),
        "nac": {f.name: getattr(st.nac, f.name) for f in fields(NacState)},
        "visual_norm": {f.name: getattr(st.visual_norm, f.name) for f in fields(feat.NormState)},
        "proprio_norm": {f.name: getattr(st.proprio_norm, f.name) for f in fields(feat.NormState)},
        "features_prev": st.features_prev,
        "psi_prev": st.psi_prev,
        "has_prev": st.has_prev,
        "policy_gen": torch.stack([g.get_state() for g in st.policy_gens]),
    }


def _generator(state: torch.Tensor) -> torch.Generator:
    gen = torch.Generator()
    gen.set_state(state.contiguous())
    return gen


def _norm_state(d: dict) -> feat.NormState:
    st = feat.NormState(**d)
    if st.mean.dim() == 1:  # written before the statistics were kept per trial: one trial
        st = feat.NormState(mean=st.mean[None], var=st.var[None], count=st.count.reshape(1))
    return st


def load_learner_state(d: dict) -> LearnerState:
    gens = d["policy_gen"]
    gens = [gens] if gens.dim() == 1 else list(gens)  # one (L,) state in files written before the trial axis
    return LearnerState(
        encoder=pathway.load_state(d["encoder"]),
        nac=NacState(**d["nac"]),
        visual_norm=_norm_state(d["visual_norm"]),
        proprio_norm=_norm_state(d["proprio_norm"]),
        features_prev=d["features_prev"],
        psi_prev=d["psi_prev"],
        has_prev=d["has_prev"],
        policy_gens=tuple(_generator(g) for g in gens),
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
    if has_resume(run_dir) or list_eval_checkpoints(run_dir):
        raise ConfigError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out folder")
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    save_toml(cfg, config_path)
    _write_meta(run_dir, cfg)
    return cfg


def save_resume(run_dir: Path, cfg: RunConfig, world: World, learner: LearnerState, iteration: int) -> None:
    payload = {"iteration": iteration, "world": json.dumps(world.state()), "learner": learner_state_dict(learner),
               "config": to_dict(cfg)}
    save_checkpoint(run_dir / RESUME_FILE, payload, kind="resume", architecture=cfg.learner.encoder.architecture,
                    keep_previous=run_dir / PREVIOUS_RESUME_FILE)


def has_resume(run_dir: Path) -> bool:
    return (run_dir / RESUME_FILE).exists() or (run_dir / PREVIOUS_RESUME_FILE).exists()


def check_same_run(path: Path, data: dict, cfg: RunConfig) -> None:
    """A checkpoint must have been written by the run whose ``config.toml`` it sits beside.

    Raises:
        CheckpointError: it was written with other settings (e.g. another run's file copied in).
    """
    try:  # through the config class, so that a setting added since the checkpoint was written takes its default
        written = to_dict(from_dict(RunConfig, data.get("config", {})))
    except ConfigError as err:
        raise CheckpointError(f"{path} holds settings this version of pursuit cannot read ({err})") from None
    keys = differing_keys(to_dict(cfg), written)
    if keys:
        shown = ", ".join(keys[:5]) + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")
        raise CheckpointError(f"{path} was written by a run with other settings than this run's config.toml "
                              f"(they differ in {shown}); it does not belong to this run folder")


def load_resume(run_dir: Path, cfg: RunConfig) -> dict:
    """The run's resume checkpoint: ``resume.pt``, or the previous one, with a warning, if that is unreadable.

    Raises:
        CheckpointError: neither can be used, or the checkpoint belongs to another run.
    """
    arch = cfg.learner.encoder.architecture
    latest, previous = run_dir / RESUME_FILE, run_dir / PREVIOUS_RESUME_FILE
    try:
        data, path = load_checkpoint(latest, kind="resume", architecture=arch), latest
    except UnreadableCheckpoint as err:
        if not previous.is_file():
            raise
        data, path = load_checkpoint(previous, kind="resume", architecture=arch), previous
        log.warning("%s; resuming from the previous one, %s, at iteration %d instead (up to %d iterations, one "
                    "checkpoint period, are computed again, with the same result)", err, previous.name,
                    int(data["iteration"]), cfg.train.resume_every_it)
    check_same_run(path, data, cfg)
    return data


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
    return train_trials([run_dir], None if cfg is None else [cfg], resume, progress, stop_at, on_window)[0]


def check_batchable(cfgs: list[RunConfig]) -> None:
    """Trials trained together must share every setting but the seed (one learner layout, one schedule)."""
    ref = to_dict(cfgs[0])
    ref.pop("seed")
    for cfg in cfgs[1:]:
        other = to_dict(cfg)
        other.pop("seed")
        if other != ref:
            keys = differing_keys(ref, other)
            raise ConfigError(f"trials trained together may differ only in the seed; these settings differ: "
                              f"{', '.join(keys)}")
    seeds = [c.seed for c in cfgs]
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"trials trained together need distinct seeds, got {seeds}")


def train_trials(run_dirs: list[str | Path], cfgs: list[RunConfig] | None = None, resume: bool = False,
                 progress: bool = True, stop_at: int | None = None, on_window=None, groups: int = 1,
                 world_processes: bool = False) -> list[Path]:
    """Train B independent trials at once, one run folder each; the learners are batched in one process.

    Each folder ends up exactly as if its trial had been trained alone by :func:`train` (same seed, same
    machine, ``train.threads = 1``): the trials share no state, only the arithmetic calls. Arguments as
    :func:`train`, one config per folder (configs may differ only in ``seed``); resuming needs every folder at
    the same iteration.

    Args:
        groups: the trials are split into this many learner batches that take turns; with ``world_processes``
            one group's worlds render while the next group's learner computes.
        world_processes: run each world in its own worker process (:class:`~pursuit.world.workers.WorldProcess`)
            instead of in this one.
    """
    run_dirs = [Path(d) for d in run_dirs]
    if cfgs is not None and len(cfgs) != len(run_dirs):
        raise ConfigError(f"train_trials: {len(run_dirs)} run folders but {len(cfgs)} configs")
    if not 1 <= groups <= len(run_dirs):
        raise ConfigError(f"train_trials: groups = {groups} must be between 1 and the number of trials ({len(run_dirs)})")
    fresh = [d for d in run_dirs if not d.exists()]
    with hold_run_folders(run_dirs, "train"):
        for d in run_dirs:
            for tmp in remove_orphan_temporaries(d):
                log.info("removed %s, left by a writer that was killed mid-checkpoint", tmp)
        with removed_on_failure(fresh):  # a run that cannot start leaves no half-made folder
            cfgs = [prepare_run(d, None if cfgs is None else cfgs[i], resume) for i, d in enumerate(run_dirs)]
            check_batchable(cfgs)
            device = resolve_device(cfgs[0].train.device)
            worlds = _make_worlds(cfgs, world_processes)
        try:
            torch.set_num_threads(cfgs[0].train.threads)
            members = [list(range(len(run_dirs)))[g::groups] for g in range(groups)]  # trial indexes of each group
            start, singles = _start_states(run_dirs, cfgs, worlds, resume)
            learners = [to_device(stack_learners([singles[i] for i in m]), device) for m in members]
            with stop_on_signals() as stop:
                _train_loop(run_dirs, cfgs, worlds, members, learners, start, resume, progress, stop_at, on_window,
                            stop)
        finally:
            for world in worlds:
                world.close()
    return run_dirs


def _make_worlds(cfgs: list[RunConfig], world_processes: bool) -> list:
    """One world per trial, in this process or each in its own; closes those made if one cannot be made."""
    if world_processes:
        from pursuit.world.workers import WorldProcess as make
    else:
        make = World
    worlds = []
    try:
        for c in cfgs:
            worlds.append(make(c.world, seed=c.seed))
    except BaseException:
        for world in worlds:
            world.close()
        raise
    return worlds


def _start_states(run_dirs: list[Path], cfgs: list[RunConfig], worlds: list, resume: bool
                  ) -> tuple[int, list[LearnerState]]:
    """The first iteration and one single-trial learner per trial: fresh, or from the resume checkpoints (whose
    world states are loaded into ``worlds``)."""
    resumable = [has_resume(d) for d in run_dirs]
    if not (resume and any(resumable)):
        return 0, [init_learner(c.learner, c.seed) for c in cfgs]
    if not all(resumable):
        missing = [str(d) for d, ok in zip(run_dirs, resumable, strict=True) if not ok]
        raise ConfigError(f"cannot resume these trials together: {', '.join(missing)} hold no {RESUME_FILE}")
    states, starts = [], []
    for d, cfg, world in zip(run_dirs, cfgs, worlds, strict=True):
        data = load_resume(d, cfg)
        starts.append(int(data["iteration"]))
        world.load_state(json.loads(data["world"]))
        states.append(load_learner_state(data["learner"]))
    if len(set(starts)) != 1:
        raise ConfigError("cannot resume these trials together: their resume checkpoints are at iterations "
                          + ", ".join(f"{d}: {it}" for d, it in zip(run_dirs, starts, strict=True)))
    log.info("resuming %s at iteration %d", ", ".join(map(str, run_dirs)), starts[0])
    return starts[0], states


def _train_loop(run_dirs, cfgs, worlds, members, learners, start, resume, progress, stop_at, on_window,
                stop: StopFlag) -> None:
    """The iterations of :func:`train_trials`; groups take turns, and a world process steps while the next
    group computes. Metrics rows gain ``learner_ms`` and ``world_ms`` (this process's time per iteration in the
    learner and waiting for or stepping the worlds). When ``stop`` is set, the loop writes the resume checkpoints
    at the end of the metrics window and raises :class:`TrainingStopped`."""
    tcfg = cfgs[0].train
    sinks = [MetricsSink(d, resume_iteration=start if resume else None) for d in run_dirs]
    windows_m = [MetricWindow() for _ in run_dirs]
    steps = [world.observe() for world in worlds]
    bar = _progress(progress, start, tcfg.iterations)
    clock = {"window": time.perf_counter(), "learner": 0.0, "world": 0.0}

    def sync(trials) -> None:
        _sync(worlds, steps, trials, clock)

    def checkpoint(save, with_worlds: bool, iteration: int) -> None:
        _checkpoint(save, run_dirs, cfgs, members, learners, worlds if with_worlds else None, iteration)

    try:
        for it in range(start, tcfg.iterations):
            if it == stop_at:
                return
            if it % tcfg.eval_every_it == 0:
                checkpoint(save_eval, False, it)
            for gi, m in enumerate(members):
                sync(m)
                learners[gi] = _group_step(cfgs, it, m, learners[gi], steps, worlds, windows_m, clock)
            done = it + 1
            logs = done % tcfg.log_every_it == 0
            saves = done % tcfg.resume_every_it == 0 or done == tcfg.iterations
            if logs or saves:
                sync(range(len(worlds)))
            if logs:
                _write_window(cfgs[0], members, learners, steps, windows_m, sinks, clock, done, bar)
                if on_window is not None:
                    on_window(done)
            stopping = logs and stop.requested is not None  # a window's end: the checkpoint holds everything
            if saves or stopping:
                checkpoint(save_resume, True, done)
            if stopping:
                raise TrainingStopped(run_dirs, done, stop.requested)
        sync(range(len(worlds)))
        checkpoint(save_eval, False, tcfg.iterations)  # the final state, whatever the checkpoint period
    finally:
        _close_progress(bar)


def _sync(worlds: list, steps: list, trials, clock: dict) -> None:
    """Wait for the worlds of ``trials`` that are still stepping in their processes."""
    t0 = time.perf_counter()
    for i in trials:
        if getattr(worlds[i], "in_flight", False):
            steps[i] = worlds[i].recv_step()
    clock["world"] += time.perf_counter() - t0


def _checkpoint(save, run_dirs, cfgs, members, learners, worlds, iteration: int) -> None:
    """One checkpoint per trial, each holding that trial alone (loadable by a single-trial run)."""
    for gi, m in enumerate(members):
        for k, i in enumerate(m):
            one = learners[gi] if len(m) == 1 else select_learner(learners[gi], k)
            args = (one,) if worlds is None else (worlds[i], one)
            save(run_dirs[i], cfgs[i], *args, iteration)


def _group_step(cfgs, it: int, m: list[int], learner: LearnerState, steps: list, worlds: list, windows_m: list,
                clock: dict) -> LearnerState:
    """One iteration of the trials ``m`` (one learner batch): learn and act, then start their worlds' steps."""
    cfg, tcfg = cfgs[0], cfgs[0].train
    t0 = time.perf_counter()
    windows, proprio, reset = observation_tensors([steps[i] for i in m])
    decision, learner = learner_step(cfg.learner, learner, windows, proprio, reset, act=it >= tcfg.controller_start_it)
    problem = check_finite(tcfg, learner, decision)
    if problem:
        seeds = ", ".join(str(cfgs[i].seed) for i in m)
        raise DivergenceError(f"training stopped at iteration {it}: {problem} (trials with seeds {seeds}). The last "
                              f"good checkpoints are kept (resume from {RESUME_FILE} after changing settings).")
    for k, i in enumerate(m):
        windows_m[i].add(**step_metrics(decision, [steps[j] for j in m], cfg.world.eye.velocity_limit_deg, trial=k))
    t1 = time.perf_counter()
    for k, i in enumerate(m):
        if hasattr(worlds[i], "send_step"):
            worlds[i].send_step(decision.actions[k])
        else:
            steps[i] = worlds[i].step(decision.actions[k])
    clock["learner"] += t1 - t0
    clock["world"] += time.perf_counter() - t1
    return learner


def _write_window(cfg: RunConfig, members, learners, steps, windows_m, sinks, clock: dict, done: int, bar) -> None:
    """One metrics row per trial at the end of a window; restarts the window and its clocks."""
    n = cfg.train.log_every_it
    elapsed = time.perf_counter() - clock["window"]
    for gi, m in enumerate(members):
        slow, learners[gi] = window_diagnostics(cfg.learner, learners[gi])
        for k, i in enumerate(m):
            row = window_row(windows_m[i].means(), done, steps[i].session_type, n / max(elapsed, 1e-9))
            row.update(slow[k], learner_ms=1e3 * clock["learner"] / n, world_ms=1e3 * clock["world"] / n)
            sinks[i].write(row)
            windows_m[i].clear()
            if i == 0:
                _report(bar, row)
    clock.update(window=time.perf_counter(), learner=0.0, world=0.0)


def _progress(enabled: bool, start: int, total: int):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, unit="it", dynamic_ncols=True, smoothing=0.05)


def _close_progress(bar) -> None:
    if bar is not None:
        bar.close()


def _report(bar, row: dict) -> None:
    text = f"reward {row.get('reward', float('nan')):.3f} rmse {row.get('rmse', float('nan')):.2f}"
    if bar is None:
        log.info("it %d: %s (%.0f it/s)", row["iteration"], text, row["it_per_s"])
        return
    bar.update(row["iteration"] - bar.n)
    bar.set_postfix_str(text)
