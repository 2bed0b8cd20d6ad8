"""Reports, inputs and outputs: what a run's analyses left on disk (``RUN/analysis/*``), read back, and how a figure
is written (PNG, PDF and the CSV behind the plot). The figures themselves are in :mod:`pursuit.reports.figures`.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CONDITIONS = ("vision_proprio", "vision", "proprio")
LABELS = {"vision_proprio": "vision + proprioception", "vision": "vision only", "proprio": "proprioception only"}
ARCH_LABELS = {"predictive": "predictive (11B)", "no_prediction": "no prediction (11C)",
               "sparse_coding": "sparse coding (11D)"}


class MissingArtifact(FileNotFoundError):
    """The runs lack the analysis a figure needs (e.g. no predictive run, or the analysis has not run yet)."""


@dataclass
class RunArtifacts:
    """What one run's analyses left on disk."""

    run_dir: Path
    architecture: str
    seed: int
    tracking: dict[int, dict]  # iteration -> tracking_*.json
    extra: dict[str, dict] = field(default_factory=dict)  # frequency, prediction, tuning, appearance

    @property
    def final_iteration(self) -> int:
        return max(self.tracking)


@dataclass
class Figure:
    name: str
    paths: list[Path]
    numbers: dict


def load_runs(run_dirs: list[str | Path]) -> list[RunArtifacts]:
    """Read the artifacts of each run folder; a folder without ``analysis/tracking_*.json`` is an error."""
    runs = []
    for d in map(Path, run_dirs):
        adir = d / "analysis"
        tracking = {int(p.stem.split("_")[1]): json.loads(p.read_text()) for p in sorted(adir.glob("tracking_*.json"))}
        if not tracking:
            raise MissingArtifact(f"{d} has no analysis/tracking_*.json; run `pursuit reproduce` (or its analyses) "
                                    f"on it first")
        cfg = tomllib.loads((d / "config.toml").read_text())
        extra = {p.stem: json.loads(p.read_text()) for p in adir.glob("*.json") if not p.stem.startswith("tracking_")}
        runs.append(RunArtifacts(d, cfg["learner"]["encoder"]["architecture"], int(cfg["seed"]), tracking, extra))
    return runs


def by_architecture(runs: list[RunArtifacts]) -> dict[str, list[RunArtifacts]]:
    """Runs grouped by encoder architecture, each group in seed order."""
    out: dict[str, list[RunArtifacts]] = {}
    for r in sorted(runs, key=lambda r: r.seed):
        out.setdefault(r.architecture, []).append(r)
    return out


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (imported on first use: the core install stays light)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


_DRAW = ContextVar("pursuit_draw_figures", default=True)


@contextmanager
def csv_only():
    """Within this block :func:`save_figure` writes the CSV behind each figure and no image: the figure functions
    still compute what the claims table needs, without the drawing, which is most of their time."""
    token = _DRAW.set(False)
    try:
        yield
    finally:
        _DRAW.reset(token)


def drawing() -> bool:
    """False inside :func:`csv_only`: a figure function that writes images itself writes none."""
    return _DRAW.get()


def save_figure(fig, out_dir: Path, name: str, header: list[str], rows: list[list]) -> list[Path]:
    """Write ``NAME.png``, ``NAME.pdf`` and ``NAME.csv`` (``header`` then ``rows``) into ``out_dir``; close ``fig``.
    Inside :func:`csv_only` only the CSV is written (the paths returned are the same)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    png, pdf, csv_path = out_dir / f"{name}.png", out_dir / f"{name}.pdf", out_dir / f"{name}.csv"
    if drawing():
        fig.tight_layout()
        fig.savefig(png, dpi=130, bbox_inches="tight")  # "tight": legends placed outside the axes stay in
        fig.savefig(pdf, bbox_inches="tight")
    pyplot().close(fig)
    with csv_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows([[f"{v:.6g}" if isinstance(v, float) else v for v in row] for row in rows])
    return [png, pdf, csv_path]


def mean_sem(values) -> tuple[float, float]:
    """Mean and standard error of the mean (NaN for one value)."""
    a = np.asarray(values, float)
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else float("nan")
