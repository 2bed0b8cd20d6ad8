"""A study stopped by Ctrl-C, SIGTERM or kill -9 while its workers train: no worker survives it, and the study,
run again, trains to the uninterrupted study's results.

The stop always lands in training, so these tests train only (``--train-only``) and compare what training wrote,
bit for bit: every evaluation checkpoint and the metrics. That analyses are cached and resumed from those is
test_study.py's to show. Two architectures keep both workers busy at the stop."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pursuit.experiments.study import grid, read_status, study_config
from pursuit.learn.run import list_eval_checkpoints
from pursuit.reproduce import reproduce

TWO_RUNS = 'architectures=["predictive", "sparse_coding"]'


@pytest.fixture(scope="module")
def trained_smoke(tmp_path_factory) -> Path:
    """The smoke study's grid trained without interruption (no analyses)."""
    out = tmp_path_factory.mktemp("trained")
    reproduce(out, study_config("smoke", [TWO_RUNS]), backend="local", workers=2, train_only=True)
    return out


def _same_training(a: Path, b: Path, learner_diff, run_metrics) -> None:
    """Everything training wrote that must not depend on a stop: the learner at each evaluation checkpoint, bit for
    bit, and the metrics."""
    evals_a, evals_b = list_eval_checkpoints(a), list_eval_checkpoints(b)
    assert evals_a.keys() == evals_b.keys() and evals_a, (a.name, sorted(evals_a), sorted(evals_b))
    for it in evals_a:
        assert learner_diff(evals_a[it], evals_b[it]) == [], (a.name, it)
    assert run_metrics(a) == run_metrics(b), a.name


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _launch_and_stop(out: Path, sig: str, at_iteration: int) -> None:
    """``pursuit reproduce`` in a child process, stopped by ``sig`` once a run's status reaches ``at_iteration``:
    a signal that asks (Ctrl-C, SIGTERM) ends it with exit status 130 and a line that says how to continue, and no
    worker outlives it, whatever the signal."""
    proc = subprocess.Popen([sys.executable, "-m", "pursuit.cli", "reproduce", "--out", str(out), "--scale", "smoke",
                             "--workers", "2", "--train-only", "--set", TWO_RUNS], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as at a terminal
    t0 = time.time()
    while not any(read_status(d).get("iteration", 0) >= at_iteration for d in out.glob("runs/*")):
        assert proc.poll() is None and time.time() - t0 < 300, f"the study ended or stalled before {sig}"
        time.sleep(0.05)
    workers = _descendants(proc.pid)
    assert workers
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=400)
    if sig != "SIGKILL":
        assert proc.returncode == 130, (sig, err)
        assert "continue with: pursuit reproduce --out" in err and "Traceback" not in err, (sig, err)
    deadline = time.time() + 60
    while any(_alive(p) for p in workers) and time.time() < deadline:
        time.sleep(0.2)
    assert not [p for p in workers if _alive(p)], f"a worker outlived the study ({sig})"
    assert any(read_status(d).get("stage") == "train" for d in out.glob("runs/*")), f"{sig} landed after training"


def test_a_study_stopped_three_times_leaves_no_process_behind_and_resumes_to_the_same_results(
        trained_smoke, tmp_path, learner_diff, run_metrics):
    """Ctrl-C, then SIGTERM on the resumed study, then kill -9 on the study resumed again, each while the workers
    train (at increasing iterations, so that every launch resumes from what the stop before it saved); the study
    run once more trains to the uninterrupted results. One study for the three signals: each stop-and-resume is a
    start from the state the previous one left, which is what a user who stops twice does, and it costs about three
    quarters of three studies from 0 (docs/speed.md, "The study-stop test: one study stopped three times")."""
    out = tmp_path / "study"
    for sig, at_iteration in (("SIGINT", 10), ("SIGTERM", 25), ("SIGKILL", 40)):
        _launch_and_stop(out, sig, at_iteration)
    study = study_config("smoke", [TWO_RUNS])
    reproduce(out, study, backend="local", workers=2, train_only=True)
    for spec in grid(study):
        _same_training(out / "runs" / spec.run_id, trained_smoke / "runs" / spec.run_id, learner_diff, run_metrics)
