"""Learn layer, metrics: per-iteration scalars averaged over a window and appended to ``metrics.jsonl`` and
``metrics.csv`` in the run folder (the reports read only these files)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path


class MetricWindow:
    """Running sums of named scalars over one logging window (plain floats, cheap to checkpoint)."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def add(self, **values: float) -> None:
        for k, v in values.items():
            if v is None or (isinstance(v, float) and math.isnan(v)):
                continue
            self.sums[k] = self.sums.get(k, 0.0) + float(v)
            self.counts[k] = self.counts.get(k, 0) + 1

    def means(self) -> dict[str, float]:
        return {k: self.sums[k] / self.counts[k] for k in self.sums}

    def clear(self) -> None:
        self.sums.clear()
        self.counts.clear()


class MetricsSink:
    """Appends one row per logging window to JSONL (source of truth) and CSV (for spreadsheets).

    On resume, rows after the checkpoint's iteration are dropped first, so a resumed run's files equal an
    uninterrupted run's.
    """

    def __init__(self, run_dir: str | Path, resume_iteration: int | None = None) -> None:
        self.jsonl = Path(run_dir) / "metrics.jsonl"
        self.csv = Path(run_dir) / "metrics.csv"
        rows = self.read(run_dir) if resume_iteration is not None else []
        rows = [r for r in rows if r["iteration"] <= (resume_iteration or 0)]
        self.jsonl.write_text("".join(json.dumps(r) + "\n" for r in rows))
        self._fields: list[str] | None = None
        self._rewrite_csv(rows)

    @staticmethod
    def read(run_dir: str | Path) -> list[dict]:
        path = Path(run_dir) / "metrics.jsonl"
        if not path.exists():
            return []
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]

    def _rewrite_csv(self, rows: list[dict]) -> None:
        self._fields = sorted({k for r in rows for k in r}, key=lambda k: (k != "iteration", k)) if rows else None
        with self.csv.open("w", newline="") as fh:
            if rows:
                writer = csv.DictWriter(fh, fieldnames=self._fields)
                writer.writeheader()
                writer.writerows(rows)

    def write(self, row: dict) -> None:
        with self.jsonl.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
        if self._fields is None or set(row) - set(self._fields):
            self._rewrite_csv(self.read(self.jsonl.parent))  # a new column: rewrite the CSV with the wider header
            return
        with self.csv.open("a", newline="") as fh:
            csv.DictWriter(fh, fieldnames=self._fields).writerow(row)


def window_row(means: dict[str, float], iteration: int, session_type: int, seconds: float) -> dict[str, float]:
    """One metrics row: window means plus derived RMSEs."""
    row = {"iteration": iteration, "session_type": session_type, "it_per_s": seconds, **means}
    if "slip_sq" in means:
        row["rmse"] = math.sqrt(means.pop("slip_sq"))
        row.pop("slip_sq", None)
    if "target_speed_sq" in means:
        row["rmse_still_eye"] = math.sqrt(means.pop("target_speed_sq"))
        row.pop("target_speed_sq", None)
    for name in ("pan", "tilt"):
        if f"_m_cross_{name}" in means:
            row.update(closed_loop_gain({k: row.pop(f"_m_{k}_{name}") for k in GAIN_MOMENTS}, name))
    return row


GAIN_MOMENTS = ("ideal", "expected", "ideal_sq", "expected_sq", "cross")


def closed_loop_gain(m: dict[str, float], axis: str) -> dict[str, float]:
    """Slope and correlation of the policy's expected acceleration on the ideal one (the slip just seen of what the
    gaze falls on) over a window, from its moments: 1 is pursuit, 0 an eye that ignores the slip
    (docs/controller.md, "Diagnostics")."""
    var_ideal = m["ideal_sq"] - m["ideal"] ** 2
    var_expected = m["expected_sq"] - m["expected"] ** 2
    cov = m["cross"] - m["ideal"] * m["expected"]
    out = {}  # undefined (a still eye, a policy that ignores its input) is left out, never written as NaN
    if var_ideal > 1e-12:
        out[f"gain_{axis}"] = cov / var_ideal
    if var_ideal * var_expected > 1e-24:
        out[f"gain_corr_{axis}"] = cov / math.sqrt(var_ideal * var_expected)
    return out
