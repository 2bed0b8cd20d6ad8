"""The whole run's configuration: one typed tree, written as ``config.toml`` into every run folder.

Dotted keys address it from the command line: ``--set world.plane.distance_m=0.5``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pursuit.config import Validated, apply_overrides, load_toml, param
from pursuit.learn.loop import LearnerConfig, TrainConfig
from pursuit.world.scene import WorldConfig


@dataclass(frozen=True, kw_only=True)
class RunConfig(Validated):
    """Everything that defines a run."""

    world: WorldConfig = field(default_factory=WorldConfig)
    learner: LearnerConfig = field(default_factory=LearnerConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    seed: int = param(0, low=0, high=2**31 - 1, doc="root seed of every named random stream")


def resolve_config(config_file: str | None, overrides: list[str]) -> RunConfig:
    """Defaults, then the config file (TOML/YAML), then ``key=value`` overrides, each validated."""
    cfg = load_toml(RunConfig, config_file) if config_file else RunConfig()
    return apply_overrides(cfg, overrides or [])
