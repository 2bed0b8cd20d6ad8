"""Learn layer, the training spine: :func:`train` (one run) and :func:`train_trials` (several seeds batched in one
process). :func:`_iterate` is the loop, to be read top to bottom: each line of its body is one step of the paper's
iteration (docs/model.md §0), and everything it changes is in an explicit :class:`TrainState`.

A run folder is what :mod:`pursuit.learn.run` writes and reads (config, metrics, evaluation checkpoints every
``train.eval_every_it`` and at 0, the latest resume checkpoint); a killed run continues from its last resume
checkpoint exactly as if it had not stopped.
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from pursuit.config import ConfigError, differing_keys, to_dict
from pursuit.learn.loop import (
    LearnerState,
    check_finite,
    init_learner,
    learner_decide,
    observation_tensors,
    resolve_device,
    select_learner,
    stack_learners,
    step_metrics,
    to_device,
    window_diagnostics,
)
from pursuit.learn.metrics import MetricsSink, MetricWindow, window_row
from pursuit.learn.run import (
    RESUME_FILE,
    branch_summary,
    branch_world_seed,
    has_resume,
    load_branch_point,
    load_learner_state,
    load_resume,
    prepare_run,
    save_eval,
    save_resume,
)
from pursuit.learn.run_config import RunConfig
from pursuit.learn.run_folder import hold_run_folders, remove_orphan_temporaries, removed_on_failure
from pursuit.learn.stopping import StopFlag, TrainingStopped, stop_on_signals
from pursuit.senses.proprio import read_arm_as_parked
from pursuit.world.scene import World, WorldStep

log = logging.getLogger(__name__)


class DivergenceError(RuntimeError):
    """Training stopped because a quantity became NaN or diverged; the last good checkpoint is kept."""


@dataclass(frozen=True)
class IterationReport:
    """What a ``callback`` of :func:`train_trials` receives after every iteration."""

    iteration: int  # iterations done
    rows: list[dict] | None  # the metrics rows written at this iteration (one per trial), None between windows


Callback = Callable[[IterationReport], None]


# ------------------------------------------------------------------------------------------------ worlds
class LocalWorlds:
    """The trials' worlds in this process: a step is taken when it is started. ``steps[i]`` is trial i's current
    observation."""

    def __init__(self, worlds: list[World]):
        self.worlds = worlds
        self.steps: list[WorldStep] = [w.observe() for w in worlds]

    def start(self, trials: list[int], actions) -> None:
        """Move each trial's eye by its action (row k of ``actions`` for ``trials[k]``) and advance its world."""
        for k, i in enumerate(trials):
            self.steps[i] = self.worlds[i].step(actions[k])

    def wait(self, trials) -> None:
        """Until the steps of ``trials`` are in ``steps`` (they are, in this process)."""


class ProcessWorlds(LocalWorlds):
    """The trials' worlds each in its own process (:class:`pursuit.world.workers.WorldProcess`): a started step
    renders there while this process computes, and :meth:`wait` collects it."""

    def start(self, trials: list[int], actions) -> None:
        for k, i in enumerate(trials):
            self.worlds[i].send_step(actions[k])

    def wait(self, trials) -> None:
        for i in trials:
            if self.worlds[i].in_flight:
                self.steps[i] = self.worlds[i].recv_step()


# ------------------------------------------------------------------------------------------------- state
@dataclass
class Clock:
    """Seconds this process spent in the learner and in (or waiting for) the worlds since the window began."""

    window_start: float = field(default_factory=time.perf_counter)
    learner_s: float = 0.0
    world_s: float = 0.0

    @contextmanager
    def timing(self, part: str) -> Iterator[None]:
        t0 = time.perf_counter()
        yield
        setattr(self, f"{part}_s", getattr(self, f"{part}_s") + time.perf_counter() - t0)

    def restart(self) -> None:
        self.window_start, self.learner_s, self.world_s = time.perf_counter(), 0.0, 0.0


@dataclass(frozen=True)
class Trials:
    """What does not change during training: the trials' folders and configs, and which trials form each learner
    batch (``groups[g]``: trial indexes; the groups take turns, so that one group's worlds render while the next
    group's learner computes)."""

    run_dirs: list[Path]
    cfgs: list[RunConfig]
    groups: list[list[int]]


@dataclass
class TrainState:
    """Everything the loop changes: the next iteration, one learner batch per group, one metrics window per trial,
    and the clock."""

    iteration: int
    learners: list[LearnerState]
    windows: list[MetricWindow]
    clock: Clock = field(default_factory=Clock)


# ------------------------------------------------------------------------------------------------- spine
def train(run_dir: str | Path, cfg: RunConfig | None = None, resume: bool = False, progress: bool = True,
          callback: Callback | None = None) -> Path:
    """Train (or continue) the run in ``run_dir``; returns the folder. ``callback`` is called after every iteration.

    Raises:
        DivergenceError: a NaN or divergence; the last resume and evaluation checkpoints stay intact.
    """
    return train_trials([run_dir], None if cfg is None else [cfg], resume, progress, callback)[0]


def train_trials(run_dirs: list[str | Path], cfgs: list[RunConfig] | None = None, resume: bool = False,
                 progress: bool = True, callback: Callback | None = None, groups: int = 1,
                 world_processes: bool = False, branch_from: list[tuple[Path, int | None]] | None = None
                 ) -> list[Path]:
    """Train B independent trials at once, one run folder each; the learners are batched in one process.

    Each folder ends up exactly as if its trial had been trained alone by :func:`train` (same seed, same
    machine, ``train.threads = 1``): the trials share no state, only the arithmetic calls. Arguments as
    :func:`train`, one config per folder (configs may differ only in ``seed``); resuming needs every folder at
    the same iteration.

    Args:
        groups: the trials are split into this many learner batches that take turns; with ``world_processes``
            one group's worlds render while the next group's learner computes.
        world_processes: run each world in its own worker process instead of in this one.
        branch_from: per new folder, (source run, iteration or None for its last evaluation checkpoint): the trial
            starts from that checkpoint's learner at that iteration, with ``cfgs``' settings (e.g. a changed step
            size) and a world restarted there with fresh streams (:func:`branch_world_seed`); the branch point
            must be the same for all trials. Settings that change the learner's shapes cannot be branched.
    """
    run_dirs = [Path(d) for d in run_dirs]
    if cfgs is not None and len(cfgs) != len(run_dirs):
        raise ConfigError(f"train_trials: {len(run_dirs)} run folders but {len(cfgs)} configs")
    if branch_from is not None and (resume or cfgs is None or len(branch_from) != len(run_dirs)):
        raise ConfigError("train_trials: a branch needs one (source, iteration) and one config per new run folder")
    if not 1 <= groups <= len(run_dirs):
        raise ConfigError(f"train_trials: groups = {groups} must be between 1 and the number of trials ({len(run_dirs)})")
    fresh = [d for d in run_dirs if not d.exists()]
    with hold_run_folders(run_dirs, "train"):
        for d in run_dirs:
            for tmp in remove_orphan_temporaries(d):
                log.info("removed %s, left by a writer that was killed mid-checkpoint", tmp)
        with removed_on_failure(fresh):  # a run that cannot start leaves no half-made folder
            points = None if branch_from is None else [load_branch_point(src, it, c)
                                                       for (src, it), c in zip(branch_from, cfgs, strict=True)]
            cfgs = [prepare_run(d, None if cfgs is None else cfgs[i], resume,
                                None if points is None else branch_summary(branch_from[i][0], points[i], cfgs[i]))
                    for i, d in enumerate(run_dirs)]
            check_batchable(cfgs)
            device = resolve_device(cfgs[0].train.device)
            worlds = _make_worlds(cfgs, world_processes)
        try:
            torch.set_num_threads(cfgs[0].train.threads)
            trials = Trials(run_dirs, cfgs, [list(range(len(run_dirs)))[g::groups] for g in range(groups)])
            start, singles = (_start_states(run_dirs, cfgs, worlds, resume) if points is None
                              else _branch_states(cfgs, worlds, points))
            state = TrainState(start, [to_device(stack_learners([singles[i] for i in m]), device) for m in trials.groups],
                               [MetricWindow() for _ in run_dirs])
            pool = (ProcessWorlds if world_processes else LocalWorlds)(worlds)
            sinks = [MetricsSink(d, resume_iteration=start if resume else None) for d in run_dirs]
            with stop_on_signals() as stop, _progress_bar(progress, start, cfgs[0].train.iterations) as bar:
                _iterate(trials, state, pool, sinks, stop, lambda row: _report(bar, row), callback)
        finally:
            for world in worlds:
                world.close()
    return run_dirs


def _iterate(trials: Trials, state: TrainState, pool: LocalWorlds, sinks: list[MetricsSink], stop: StopFlag,
             show: Callable[[dict], None], callback: Callback | None) -> None:
    """The iterations from ``state.iteration`` on. When ``stop`` is set, the loop writes the resume checkpoints at
    the end of the metrics window and raises :class:`TrainingStopped`."""
    cfg, tcfg = trials.cfgs[0], trials.cfgs[0].train
    for it in range(state.iteration, tcfg.iterations):
        if it % tcfg.eval_every_it == 0:
            _save(trials, state, save_eval, it)  # the learner as it enters iteration it (Fig. 6)
        for g, members in enumerate(trials.groups):
            with state.clock.timing("world"):
                pool.wait(members)  # frames and proprioception of t
            with state.clock.timing("learner"):
                windows, proprio, reset = observation_tensors([pool.steps[i] for i in members])
                proprio = _arm_dropout(trials, members, state.learners[g], proprio)
                # encode; reward r(t) of the previous action; actor-critic update; a(t)
                decision, finish = learner_decide(cfg.learner, state.learners[g], windows, proprio, reset,
                                                  act=it >= tcfg.controller_start_it)
                steps = [pool.steps[j] for j in members]  # t's, before the worlds move on
            with state.clock.timing("world"):
                pool.start(members, decision.actions)  # eye moves (Eq. 1), the arm babbles, the next frames render
            with state.clock.timing("learner"):  # in world processes, this runs while they render
                for k, i in enumerate(members):
                    state.windows[i].add(**step_metrics(decision, steps, cfg.world.eye.velocity_limit_deg, trial=k))
                state.learners[g] = finish()  # predictor and stage-2 steps, ψ, entropy step
                _check_finite(trials, members, it, state.learners[g], decision)
        state.iteration = done = it + 1
        logs, saves = done % tcfg.log_every_it == 0, done % tcfg.resume_every_it == 0 or done == tcfg.iterations
        if logs or saves:
            pool.wait(range(len(pool.worlds)))
        rows = _write_window(trials, state, pool, sinks, show) if logs else None
        stopping = logs and stop.requested is not None  # a window's end: the checkpoint holds everything
        if saves or stopping:
            _save(trials, state, save_resume, done, pool.worlds)
        if stopping:
            raise TrainingStopped(trials.run_dirs, done, stop.requested)
        if callback is not None:
            callback(IterationReport(done, rows))
    pool.wait(range(len(pool.worlds)))
    _save(trials, state, save_eval, tcfg.iterations)  # the final state, whatever the checkpoint period


# ----------------------------------------------------------------------------------------------- helpers
def _arm_dropout(trials: Trials, members: list[int], learner: LearnerState, proprio: torch.Tensor) -> torch.Tensor:
    """The readings (B, 16) with each trial's arm read as parked (the vision-only test's input) with probability
    ``train.arm_dropout`` (docs/controller.md, "Reading the arm as parked"), drawn from the trial's policy stream so
    that a run stays reproducible; the default (0) draws nothing."""
    rate = trials.cfgs[0].train.arm_dropout
    if rate == 0:
        return proprio
    parked = torch.cat([torch.rand(1, generator=gen) < rate for gen in learner.policy_gens])
    rest = np.stack([trials.cfgs[i].world.arm_rest.pose_deg for i in members])
    return torch.where(parked[:, None], torch.from_numpy(read_arm_as_parked(proprio.numpy(), rest)), proprio)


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


def _make_worlds(cfgs: list[RunConfig], world_processes: bool) -> list:
    """One world per trial, in this process or each in its own (started side by side); closes those made if one
    cannot be made."""
    if world_processes:
        from pursuit.world.workers import start_world_processes

        return start_world_processes([(c.world, c.seed) for c in cfgs])
    worlds = []
    try:
        for c in cfgs:
            worlds.append(World(c.world, seed=c.seed))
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


def _branch_states(cfgs: list[RunConfig], worlds: list, points: list[dict]) -> tuple[int, list[LearnerState]]:
    """The branch point's iteration and learners; each world restarts its curriculum there (a reset, so the
    first transition is not learnt from)."""
    starts = {int(p["iteration"]) for p in points}
    if len(starts) != 1:
        raise ConfigError(f"trials branched together must start at one iteration, got {sorted(starts)}")
    start = starts.pop()
    for cfg, world in zip(cfgs, worlds, strict=True):
        world.start(branch_world_seed(cfg.seed, start), start)
    log.info("branching at iteration %d", start)
    return start, [load_learner_state(p["learner"]) for p in points]


def _check_finite(trials: Trials, members: list[int], it: int, learner: LearnerState, decision) -> None:
    problem = check_finite(trials.cfgs[0].train, learner, decision)
    if problem:
        seeds = ", ".join(str(trials.cfgs[i].seed) for i in members)
        raise DivergenceError(f"training stopped at iteration {it}: {problem} (trials with seeds {seeds}). The last "
                              f"good checkpoints are kept (resume from {RESUME_FILE} after changing settings).")


def _save(trials: Trials, state: TrainState, save, iteration: int, worlds: list | None = None) -> None:
    """One checkpoint per trial, each holding that trial alone (loadable by a single-trial run)."""
    for g, members in enumerate(trials.groups):
        for k, i in enumerate(members):
            one = state.learners[g] if len(members) == 1 else select_learner(state.learners[g], k)
            args = (one,) if worlds is None else (worlds[i], one)
            save(trials.run_dirs[i], trials.cfgs[i], *args, iteration)


def _write_window(trials: Trials, state: TrainState, pool: LocalWorlds, sinks: list[MetricsSink],
                  show: Callable[[dict], None]) -> list[dict]:
    """One metrics row per trial at the end of a window (with ``learner_ms`` and ``world_ms``, this process's time
    per iteration in each); restarts the windows and the clock. Returns the rows in trial order."""
    cfg = trials.cfgs[0]
    n, clock = cfg.train.log_every_it, state.clock
    elapsed = time.perf_counter() - clock.window_start
    rows: dict[int, dict] = {}
    for g, members in enumerate(trials.groups):
        slow, state.learners[g] = window_diagnostics(cfg.learner, state.learners[g])  # resets its counters
        for k, i in enumerate(members):
            row = window_row(state.windows[i].means(), state.iteration, pool.steps[i].session_type,
                             n / max(elapsed, 1e-9))
            row.update(slow[k], learner_ms=1e3 * clock.learner_s / n, world_ms=1e3 * clock.world_s / n)
            sinks[i].write(row)
            state.windows[i].clear()
            rows[i] = row
    show(rows[0])
    clock.restart()
    return [rows[i] for i in range(len(rows))]


@contextmanager
def _progress_bar(enabled: bool, start: int, total: int):
    if not enabled:
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(total=total, initial=start, unit="it", dynamic_ncols=True, smoothing=0.05)
    try:
        yield bar
    finally:
        bar.close()


def _report(bar, row: dict) -> None:
    text = f"reward {row.get('reward', float('nan')):.3f} rmse {row.get('rmse', float('nan')):.2f}"
    if bar is None:
        log.info("it %d: %s (%.0f it/s)", row["iteration"], text, row["it_per_s"])
        return
    bar.update(row["iteration"] - bar.n)
    bar.set_postfix_str(text)
