"""The whole study in one call, above the experiments and the reports it composes: train the grid, analyse every
run, draw every figure and write the report (``pursuit reproduce``).

Layout of ``out``::

    study.toml              the resolved StudyConfig (a second call with other settings is refused)
    runs/<arch>-t<k>-<hash>/ one training run each (config.toml, metrics.jsonl, checkpoints/, analysis/)
    figures/                PNG + PDF + CSV per figure
    report.md, report.html  every figure and the claims table
"""

from __future__ import annotations

import sys
import time
from functools import partial
from pathlib import Path

from pursuit.config import ConfigError, differing_keys, load_toml, save_toml, to_dict
from pursuit.experiments import backends
from pursuit.experiments.pipeline import run_pipeline, train_group
from pursuit.experiments.study import StudyConfig, grid, read_status, run_folder
from pursuit.reports.study_report import write_report


def prepare_study(out: str | Path, study: StudyConfig) -> Path:
    """Create ``out`` or check that it holds the same study (its runs are cached there)."""
    out = Path(out)
    path = out / "study.toml"
    if path.exists():
        existing = load_toml(StudyConfig, path)
        changed = differing_keys(to_dict(existing), to_dict(study))
        if changed:
            raise ConfigError(f"{out} holds a study with other settings (differs in: {', '.join(changed)}); "
                              f"use another --out folder or the same --scale and --set values")
    else:
        out.mkdir(parents=True, exist_ok=True)
        save_toml(study, path)
    return out


class Progress:
    """One line per change (and a heartbeat): done / running (with the stage and iteration) / queued, the
    training's ETA from the iteration rates measured so far, and where the report will be.

    Args:
        names: the run folder of each job.
        iterations: training iterations per run (for the ETA).
        workers: jobs that run at a time.
        report: the report's path, shown on every line.
    """

    def __init__(self, names: dict[str, Path], iterations: int = 0, workers: int = 1, report: Path | None = None,
                 stream=sys.stderr, heartbeat_s: float = 60.0):
        self.names, self.iterations, self.workers, self.report = names, iterations, workers, report
        self.stream, self.heartbeat_s = stream, heartbeat_s
        self.last_line, self.last_time, self.t0 = "", 0.0, time.monotonic()
        self.first_seen: dict[str, tuple[float, int]] = {}  # job -> (time, iteration) when first seen training

    def __call__(self, state: dict) -> None:
        now = time.monotonic()
        running, statuses = [], {name: read_status(self.names[name]) for name in self.names}
        for name in state["running"]:
            st = statuses[name]
            where = st.get("stage", "starting")
            if "iteration" in st:
                where += f" {st['iteration'] / 1000:g}k/{st['of'] / 1000:g}k"
                self.first_seen.setdefault(name, (now, st["iteration"]))
            running.append(f"{name} ({where})")
        line = (f"[study] done {len(state['done'])}/{len(self.names)} | running: {', '.join(running) or '-'} | "
                f"queued: {len(state['queued'])}")
        if line != self.last_line or now - self.last_time > self.heartbeat_s:
            eta = self.training_eta(statuses, now)
            tail = (f" | training ETA {eta}" if eta else "") + (f" | report: {self.report}" if self.report else "")
            print(f"{(now - self.t0) / 60:6.1f} min {line}{tail}", file=self.stream, flush=True)
            self.last_line, self.last_time = line, now

    def training_eta(self, statuses: dict[str, dict], now: float) -> str:
        """The remaining training time at the iteration rate measured so far ('' until one is measured)."""
        rates = [(statuses[n].get("iteration", it0) - it0) / (now - t0)
                 for n, (t0, it0) in self.first_seen.items() if now - t0 > 1.0]
        rates = [r for r in rates if r > 0]
        if not rates or not self.iterations:
            return ""
        left = sum(self.iterations - min(statuses[n].get("iteration", 0), self.iterations) for n in self.names
                   if statuses[n].get("stage") in (None, "train", "starting"))
        seconds = left / (sum(rates) / len(rates) * max(1, min(self.workers, len(self.names))))
        return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def _train_groups(specs: list, size: int) -> list[list]:
    """Consecutive trials of each architecture, ``size`` at a time (they may differ only in the seed)."""
    by_arch: dict[str, list] = {}
    for spec in specs:
        by_arch.setdefault(spec.architecture, []).append(spec)
    return [runs[i:i + size] for runs in by_arch.values() for i in range(0, len(runs), size)]


def reproduce(out: str | Path, study: StudyConfig, backend: str = "local", workers: int = 2,
              address: str | None = None, train_only: bool = False, figures: bool = True) -> Path:
    """Run the study in ``out`` (see the module doc); returns the report's path (or ``out`` with train_only)."""
    out = prepare_study(out, study)
    specs = grid(study)
    dirs = {spec.run_id: run_folder(out, spec) for spec in specs}
    study_dict = to_dict(study)
    if backend not in ("local", "ray"):
        raise ConfigError(f"unknown backend {backend!r}; choose local or ray")
    run = backends.run_local if backend == "local" else partial(backends.run_ray, address=address)
    report = out / "report.md"
    if study.trials_per_process > 1:  # train the groups first; the pipeline then finds the runs trained
        groups = _train_groups(specs, study.trials_per_process)
        train_jobs = [("+".join(s.run_id for s in g), ([str(dirs[s.run_id]) for s in g],
                                                       [to_dict(s.config) for s in g])) for g in groups]
        run(train_group, train_jobs, workers, Progress({name: dirs[g[0].run_id] for (name, _), g
                                                        in zip(train_jobs, groups, strict=True)},
                                                       study.iterations, workers, report))
    jobs = [(spec.run_id, (str(dirs[spec.run_id]), to_dict(spec.config), study_dict, train_only)) for spec in specs]
    run(run_pipeline, jobs, workers, Progress(dirs, study.iterations, workers, None if train_only else report))
    if train_only:
        return out
    return write_report(out, study, specs, figures=figures)
