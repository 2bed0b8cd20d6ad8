"""Experiments layer, the study: the grid of training runs behind the paper's figures (three architectures of
Fig. 11 × independent training trials), each run cached in a folder named by a hash of its resolved config, and
the settings of the per-run analyses that the figures read. What a study's worker does with one run is
:mod:`pursuit.experiments.pipeline`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

from pursuit.config import ConfigError, Validated, apply_overrides, param, to_dict
from pursuit.experiments.tuning import GratingConfig
from pursuit.learn.evaluate import EvalConfig
from pursuit.learn.run_config import RunConfig
from pursuit.world.scene import ON_HAND_RADIUS_M

ARCHITECTURES = ("predictive", "no_prediction", "sparse_coding")


@dataclass(frozen=True, kw_only=True)
class FrequencyConfig(Validated):
    """Sinusoidal hand motion in pan relative to the eye (Fig. 8–9; docs/model.md §9.3)."""

    frequencies_hz: tuple[float, ...] = param((0.5, 1.0, 1.5, 2.0), low=0.0, low_open=True, doc="test frequencies")
    amplitude_deg: float = param(6.0, low=0.0, low_open=True, doc="hand swing ± this many degrees in pan")
    cycles: int = param(5, low=2, doc="cycles per test; the first is skipped by the sine fit")
    period_s: float = param(0.04, low=0.0, low_open=True, doc="one iteration (paper: 40 ms)")
    distance_m: float = param(0.6, low=0.05, doc="background plane distance")


@dataclass(frozen=True, kw_only=True)
class AppearanceConfig(Validated):
    """The wrist moves sinusoidally during test trajectories; the model is told nothing about it."""

    amplitude_deg: tuple[float, float, float] = param((30.0, 15.0, 15.0), low=0.0, doc="wrist prosup, pitch, yaw")
    frequency_hz: float = param(0.5, low=0.0, low_open=True, doc="wrist sinusoid frequency")
    n_trajectories: int = param(5, low=1, doc="the first n trajectories of the final test set")
    on_hand_radius_m: float = param(ON_HAND_RADIUS_M, low=0.0, low_open=True, doc="gaze counts as on the hand within this "
                                    "distance of the palm centre, in the palm plane")


@dataclass(frozen=True, kw_only=True)
class PredictionAccuracyConfig(Validated):
    """Fig. 4C,D: eye and arm move independently; saccade back to the hand when it leaves the fovea."""

    iterations: int = param(10_000, low=2, doc="iterations (paper: 10,000)")
    eye_velocity_sd_deg: tuple[float, float] = param((0.7337, 0.6387), low=0.0, doc="pan, tilt deg/sample")
    saccade_radius_m: float = param(0.06, low=0.0, low_open=True, doc="saccade when the gaze is further than "
                                    "this from the palm centre")
    gabor_nodes: int = param(256, low=1, high=256, doc="Gabor fits for the first n nodes of each scale (all: 256)")


@dataclass(frozen=True, kw_only=True)
class StudyConfig(Validated):
    """The grid and the protocols of every analysis. ``--scale`` picks a preset (:data:`SCALES`)."""

    architectures: tuple[str, ...] = param(ARCHITECTURES, doc="encoder architectures (Fig. 11 B, C, D)")
    trials: int = param(3, low=1, doc="independent training trials per architecture (seeds base_seed + k)")
    base_seed: int = param(0, low=0, doc="seed of the first trial")
    iterations: int = param(400_000, low=1, doc="training iterations per run")
    eval_every_it: int = param(80_000, low=1, doc="evaluation checkpoints (Fig. 6)")
    run_overrides: tuple[str, ...] = param((), doc="KEY=VALUE settings applied to every run (pursuit config)")
    curve: EvalConfig = field(default_factory=EvalConfig)
    final: EvalConfig = field(default_factory=EvalConfig)
    final_greedy: bool = param(True, doc="also track the final test set with V+P and the most probable action "
                               "(separates the learned policy from its exploration noise)")
    reference_epochs: int = param(200, low=1, doc="passes of Adam that fit the final test's supervised and distilled "
                                  "actors (learn/references.py)")
    frequency: FrequencyConfig = field(default_factory=FrequencyConfig)
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    prediction: PredictionAccuracyConfig = field(default_factory=PredictionAccuracyConfig)
    gratings: GratingConfig = field(default_factory=GratingConfig)
    threads: int = param(1, low=1, doc="torch threads per run (one run per worker)")
    trials_per_process: int = param(
        1, low=1, doc="train this many trials of an architecture together in one process (train_trials, each run "
        "still bit-equal to training it alone); worth it where the learner runs on a GPU (train.device in "
        "run_overrides), not on a few CPU cores, where one run per process is faster (pursuit bench --trials)")

    def _check(self) -> None:
        unknown = [a for a in self.architectures if a not in ARCHITECTURES]
        if unknown or not self.architectures:
            raise ConfigError(f"architectures: {unknown or '()'} not allowed; choose from {ARCHITECTURES}")
        if "predictive" not in self.architectures:
            raise ConfigError("architectures must include 'predictive' (the ablation compares against it)")


#: a tiny learner for checks of the code paths, not of the model: an 8 x 8 sub-lattice of the stage-1 map (stage 2's
#: input 228 -> 256-d, still fewer rows than columns, so the burn-in sums in the input's coordinates as at the paper's
#: sizes), a 4 x 4 stage-2 lattice per scale on a 32-d PCA-reduced whitened input (or 16 atoms; φ_v 32-d) and two
#: small dead-leaves textures (5.2 texels per degree). The smoke preset and the tests' short runs use it; at the
#: paper's sizes the smoke study was the test suite's largest single cost (docs/speed.md, "The smoke study's tiny
#: learner"), the 32-d input takes a quarter off a short run (docs/speed.md, "Stop 40") and the stage-1 sub-lattice
#: the burn-in's whitener (docs/speed.md, "Stop 43")
TINY_LEARNER: tuple[str, ...] = (
    "learner.encoder.stage1_nodes=64", "learner.encoder.stage2.n_nodes=16", "learner.encoder.stage2.pca_dim=32",
    "learner.encoder.sparse.n_atoms=16",
    "learner.controller.actor.n_visual=32",
    'world.textures.source="dead_leaves"', "world.textures.n_dead_leaves=2", "world.textures.size_px=[712, 474]",
)

#: presets: ``smoke`` exercises every code path in minutes; ``medium`` takes about 3 h on a 2-core machine (with
#: the analyses); ``paper`` is the paper's protocol, about a day there (README).
SCALES: dict[str, list[str]] = {
    "smoke": [
        "trials=1", "iterations=60", "eval_every_it=30",
        "run_overrides=" + json.dumps(["train.controller_start_it=20", "train.log_every_it=10", "train.resume_every_it=30",
                                       "learner.encoder.stage2.warmup_it=10", "learner.encoder.stage2.burnin_it=10",
                                       *TINY_LEARNER]),
        "curve.n_trajectories=1", "curve.length_it=15", "final.n_trajectories=2", "final.length_it=20",
        "reference_epochs=20", "frequency.frequencies_hz=[2.0]", "frequency.cycles=2", "appearance.n_trajectories=1",
        "prediction.iterations=20", "prediction.gabor_nodes=8",
        "gratings.wavelengths_px=[4.0, 8.0]", "gratings.n_orientations=4", "gratings.n_phases=2",
        "gratings.v_step_deg=1.0",
    ],
    "medium": [
        "trials=3", "iterations=30000", "eval_every_it=10000",
        "curve.n_trajectories=4", "curve.length_it=300", "final.n_trajectories=10", "final.length_it=300",
        "prediction.iterations=2000",
    ],
    "paper": [],
}


def study_config(scale: str, overrides: list[str] | None = None) -> StudyConfig:
    """The preset ``scale`` with ``KEY=VALUE`` overrides on top."""
    if scale not in SCALES:
        raise ConfigError(f"unknown scale {scale!r}; choose from {sorted(SCALES)}")
    return apply_overrides(StudyConfig(), SCALES[scale] + list(overrides or []))


@dataclass(frozen=True)
class RunSpec:
    """One cell of the grid."""

    architecture: str
    trial: int
    config: RunConfig

    @property
    def run_id(self) -> str:
        return f"{self.architecture}-t{self.trial}-{config_hash(self.config)}"


def config_hash(cfg: RunConfig) -> str:
    """10 hex digits of the SHA-256 of the resolved config (canonical JSON): equal configs share a cache entry.

    ``train.device`` is left out: where the learner computes is not part of the experiment (and runs cached
    before the setting existed keep their names); so is ``learner.encoder.stage1_nodes`` when 0 (the whole map, what
    every run cached before the setting existed used)."""
    d = to_dict(cfg)
    d["train"].pop("device", None)
    if not d["learner"]["encoder"].get("stage1_nodes"):
        d["learner"]["encoder"].pop("stage1_nodes", None)
    text = json.dumps(d, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def grid(study: StudyConfig) -> list[RunSpec]:
    """Every run of the study, predictive first (the reference every comparison needs), trials interleaved."""
    specs = []
    for trial in range(study.trials):
        for arch in study.architectures:
            cfg = apply_overrides(RunConfig(), [
                f'learner.encoder.architecture="{arch}"', f"seed={study.base_seed + trial}",
                f"train.iterations={study.iterations}", f"train.eval_every_it={study.eval_every_it}",
                f"train.threads={study.threads}", *study.run_overrides])
            specs.append(RunSpec(arch, trial, cfg))
    return specs


def run_folder(out: str | Path, spec: RunSpec) -> Path:
    return Path(out) / "runs" / spec.run_id


def write_status(run_dir: Path, stage: str, **extra) -> None:
    """A small JSON the progress display polls (written atomically)."""
    tmp = run_dir / "status.json.tmp"
    tmp.write_text(json.dumps({"stage": stage, **extra}))
    tmp.replace(run_dir / "status.json")


def read_status(run_dir: Path) -> dict:
    try:
        return json.loads((run_dir / "status.json").read_text())
    except (OSError, ValueError):
        return {}
