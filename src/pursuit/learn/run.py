"""Learn layer, run folders: a training run is a folder holding the resolved config, metrics, evaluation
checkpoints (every 80,000 iterations and at 0, for Fig. 6) and the latest resume checkpoint. This module writes and
reads them (the learner's state as plain tensors, the checks that a checkpoint belongs to its folder); the training
that fills them is :mod:`pursuit.learn.train`.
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
from pursuit.learn.loop import LearnerState, init_learner
from pursuit.learn.run_config import RunConfig
from pursuit.rng import derived_seed
from pursuit.world.scene import World

log = logging.getLogger(__name__)
RESUME_FILE = "resume.pt"
PREVIOUS_RESUME_FILE = "resume.previous.pt"  # the one before: the fallback if resume.pt cannot be read
TIMING_KEYS = ("it_per_s", "learner_ms", "world_ms")  # metrics that measure this machine, not the run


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
        "actions_prev": st.actions_prev,
        "has_prev": st.has_prev,
        "policy_gen": torch.stack([g.get_state() for g in st.policy_gens]),
    }


def _generator(state: torch.Tensor) -> torch.Generator:
    gen = torch.Generator()
    gen.set_state(state.contiguous())
    return gen


def load_learner_state(d: dict) -> LearnerState:
    return LearnerState(
        encoder=pathway.load_state(d["encoder"]),
        nac=NacState(**d["nac"]),
        visual_norm=feat.NormState(**d["visual_norm"]),
        proprio_norm=feat.NormState(**d["proprio_norm"]),
        features_prev=d["features_prev"],
        psi_prev=d["psi_prev"],
        actions_prev=d["actions_prev"],
        has_prev=d["has_prev"],
        policy_gens=tuple(_generator(g) for g in d["policy_gen"]),
    )


# --------------------------------------------------------------------------------------------- run folder
def _write_meta(run_dir: Path, cfg: RunConfig, branch: dict | None = None) -> None:
    meta = {
        "pursuit_version": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "machine": platform.machine(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "architecture": cfg.learner.encoder.architecture,
    }
    if branch is not None:
        meta["branched_from"] = branch
    (run_dir / "meta.json").write_text(json.dumps(meta, indent=2))


def prepare_run(run_dir: str | Path, cfg: RunConfig | None, resume: bool, branch: dict | None = None) -> RunConfig:
    """Create (or, when resuming, check) the run folder and return the run's config; ``branch`` (what
    :func:`branch_summary` returns) is recorded in ``meta.json``."""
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
    _write_meta(run_dir, cfg, branch)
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


def load_branch_point(source: str | Path, iteration: int | None, cfg: RunConfig) -> dict:
    """The evaluation checkpoint of run ``source`` at ``iteration`` (None: its last) that a branch starts from.

    Raises:
        ConfigError: ``source`` is not a run folder, has no checkpoint at ``iteration`` (the error lists those it
            has), or the branch would not train past it.
        CheckpointError: the checkpoint is unreadable or of another architecture than ``cfg``'s.
    """
    source = Path(source)
    if not (source / "config.toml").is_file():
        raise ConfigError(f"cannot branch from {source}: it holds no config.toml (not a pursuit run folder?)")
    available = list_eval_checkpoints(source)
    if not available:
        raise ConfigError(f"cannot branch from {source}: it holds no evaluation checkpoints")
    if iteration is None:
        iteration = max(available)
    if iteration not in available:
        raise ConfigError(f"cannot branch from {source} at iteration {iteration}: its evaluation checkpoints are at "
                          + ", ".join(map(str, available)))
    if iteration >= cfg.train.iterations:
        raise ConfigError(f"a branch from iteration {iteration} must train further: train.iterations is "
                          f"{cfg.train.iterations}")
    data = load_checkpoint(available[iteration], kind="evaluation", architecture=cfg.learner.encoder.architecture)
    # the fresh learners of both configs: some tensors (the whiteners) take their size only as the run trains
    written = from_dict(RunConfig, data.get("config", {}))
    wanted, held = (_tensor_shapes(learner_state_dict(init_learner(c.learner, c.seed))) for c in (cfg, written))
    differ = sorted(k for k in wanted.keys() | held.keys() if wanted.get(k) != held.get(k))
    if differ:
        raise ConfigError(f"cannot branch from {source} with these settings: they change the learner's shapes "
                          f"({', '.join(differ[:3])}{' ...' if len(differ) > 3 else ''}); a branch may change step "
                          "sizes and schedules, not sizes")
    return data


def _tensor_shapes(d: dict, prefix: str = "") -> dict[str, tuple[int, ...]]:
    """The shape of every tensor in a nested state dict, by dotted name."""
    shapes: dict[str, tuple[int, ...]] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            shapes.update(_tensor_shapes(value, f"{prefix}{key}."))
        elif isinstance(value, torch.Tensor):
            shapes[prefix + key] = tuple(value.shape)
    return shapes


def branch_summary(source: str | Path, data: dict, cfg: RunConfig) -> dict:
    """What ``meta.json`` records of a branch: the source run, the iteration and the settings that differ."""
    written = to_dict(from_dict(RunConfig, data.get("config", {})))
    return {"run": str(source), "iteration": int(data["iteration"]),
            "changed_settings": differing_keys(written, to_dict(cfg))}


def branch_world_seed(seed: int, iteration: int) -> int:
    """The world seed of a branch from ``iteration``: fresh streams, so that the branch does not replay the
    trajectories its source saw from iteration 0."""
    return derived_seed(seed, iteration)


def save_eval(run_dir: Path, cfg: RunConfig, learner: LearnerState, iteration: int) -> None:
    payload = {"iteration": iteration, "learner": learner_state_dict(learner), "config": to_dict(cfg)}
    save_checkpoint(eval_checkpoint_path(run_dir, iteration), payload, kind="evaluation",
                    architecture=cfg.learner.encoder.architecture)
