"""Experiments layer, one run's pipeline in a study's worker: train (or resume a killed run, or skip a finished one),
then each analysis of :mod:`pursuit.experiments.analyses` that has no artifact yet. Every step is idempotent, so an
interrupted study continues where it stopped and a finished one costs nothing to re-run. The functions are
top-level and fed plain dicts so that process pools and Ray can ship them.
"""

from __future__ import annotations

from pathlib import Path

from pursuit.experiments import analyses
from pursuit.experiments.study import StudyConfig, write_status
from pursuit.learn.run_config import RunConfig


def train_group(run_dirs: list[str], run_cfgs: list[dict]) -> dict:
    """Train runs together in one process (``trials_per_process``; one run alone is the ordinary case), each
    resuming where it stopped; finished runs are left alone, and runs that cannot continue together (other
    resume points, or a folder not yet created beside one that was) go in separate batches. Top-level and fed
    plain dicts, like :func:`run_pipeline`."""
    import logging

    from pursuit.config import from_dict
    from pursuit.learn.run import has_resume, list_eval_checkpoints, load_resume
    from pursuit.learn.train import train_trials

    logging.basicConfig(level=logging.WARNING)
    batches: dict[tuple[int, bool], list[tuple[Path, RunConfig]]] = {}
    for d, c in zip(run_dirs, run_cfgs, strict=True):
        path, cfg = Path(d), from_dict(RunConfig, c)
        if cfg.train.iterations in list_eval_checkpoints(path):
            continue
        start = int(load_resume(path, cfg)["iteration"]) if has_resume(path) else 0
        batches.setdefault((start, (path / "config.toml").exists()), []).append((path, cfg))
    for (_, resume), members in sorted(batches.items()):
        paths = [m[0] for m in members]
        total = members[0][1].train.iterations
        for p in paths:
            p.mkdir(parents=True, exist_ok=True)
            write_status(p, "train")

        def show(report, paths=paths, total=total) -> None:
            if report.rows is not None:  # a metrics window ended
                for p in paths:
                    write_status(p, "train", iteration=report.iteration, of=total)

        train_trials(paths, None if resume else [m[1] for m in members], resume=resume, progress=False,
                     callback=show)
    for d in run_dirs:
        write_status(Path(d), "trained")
    return {}


def run_pipeline(run_dir: str, run_cfg: dict, study_cfg: dict, train_only: bool = False) -> dict:
    """Train one run (resuming or skipping as needed), then compute its missing analyses. Top-level and fed
    plain dicts so that process pools and Ray can ship it. Returns the run's analysis summary."""
    import torch

    from pursuit.config import from_dict

    train_group([run_dir], [run_cfg])
    if train_only:
        return {}
    study = from_dict(StudyConfig, study_cfg)
    torch.set_num_threads(from_dict(RunConfig, run_cfg).train.threads)
    path = Path(run_dir)
    summary = analyses.analyse_run(path, study, on_stage=lambda name: write_status(path, name))
    write_status(path, "done")
    return summary
