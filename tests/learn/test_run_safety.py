"""A run a user can stop, restart and trust: stop signals, one writer per folder, the previous checkpoint as a
fallback, leftovers removed, another run's checkpoint refused, and every expected failure as one line (exit 2)."""

import os
import signal
import subprocess
import sys
import time

import pytest

from pursuit.cli import main
from pursuit.learn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from pursuit.learn.evaluate import check_evaluation_checkpoint
from pursuit.learn.run import PREVIOUS_RESUME_FILE, RESUME_FILE, list_eval_checkpoints
from pursuit.learn.run_folder import RunFolderBusy, hold_run_folder
from pursuit.learn.train import train

from .test_train_evaluate import SHORT, short_config

LONGER = "train.iterations=240"  # long enough that a signal sent after the first window arrives mid-run


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of the longer short config."""
    return train(tmp_path_factory.mktemp("reference") / "run", short_config(LONGER), progress=False)


def _cli(*args):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return [sys.executable, "-m", "pursuit.cli", *args], env


def _start_training(run_dir):
    overrides = [a for item in [*SHORT, LONGER] for a in ("--set", item)]
    cmd, env = _cli("train", "--out", str(run_dir), "--quiet", *overrides)
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_interrupt)


def _default_interrupt():
    # a test run in the background (`pytest &`) inherits an ignored SIGINT, which the child would keep ignoring,
    # as a background job should; a user at a terminal has the default
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_first_window(proc, run_dir, timeout_s=240):
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        metrics = run_dir / "metrics.jsonl"
        if metrics.exists() and metrics.read_text().strip():
            return
        if proc.poll() is not None:
            raise AssertionError(f"training ended early: {proc.communicate()}")
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("no metrics window within the timeout")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_a_stop_signal_saves_and_the_run_resumes_to_the_same_result(tmp_path, reference, sig, learner_diff, run_metrics):
    run_dir = tmp_path / "run"
    proc = _start_training(run_dir)
    _wait_for_first_window(proc, run_dir)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 130, err
    assert f"stopped by {sig.name} at iteration" in err and f"pursuit train --resume {run_dir}" in err
    stopped_at = load_checkpoint(run_dir / RESUME_FILE, kind="resume")["iteration"]
    assert 20 <= stopped_at < 240 and stopped_at % 20 == 0  # at a metrics window's end
    assert "Traceback" not in err
    train(run_dir, resume=True, progress=False)
    assert run_metrics(run_dir) == run_metrics(reference)
    assert learner_diff(list_eval_checkpoints(run_dir)[240], list_eval_checkpoints(reference)[240]) == []


def test_a_second_ctrl_c_stops_at_once(tmp_path):
    run_dir = tmp_path / "run"
    proc = _start_training(run_dir)
    _wait_for_first_window(proc, run_dir)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and f"pursuit train --resume {run_dir}" in err


def test_one_writer_per_run_folder_and_a_dead_holder_never_blocks(tmp_path):
    run_dir = tmp_path / "run"
    with hold_run_folder(run_dir, "train"):
        with pytest.raises(RunFolderBusy, match=f"in use by PID {os.getpid()} \\(train\\)"):
            train(run_dir, short_config(), progress=False)
        assert main(["train", "--resume", str(run_dir)]) == 2  # refused at once, as one line
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pursuit.learn.run_folder import hold_run_folder\n"
        f"with hold_run_folder({str(run_dir)!r}, 'train'):\n    print('held', flush=True); time.sleep(600)")],
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(RunFolderBusy, match=f"PID {holder.pid}"):
        with hold_run_folder(run_dir, "evaluate"):
            pass
    holder.kill()  # kill -9: no tidying up
    holder.wait()
    with hold_run_folder(run_dir, "train"):
        pass


def test_a_corrupt_latest_checkpoint_falls_back_to_the_previous_one(tmp_path, reference, caplog, train_killed_at,
                                                                   learner_diff, run_metrics):
    run_dir = tmp_path / "run"
    train_killed_at(train, run_dir, short_config(LONGER), progress=False, at=97)  # resume checkpoints at 40 and 80
    assert load_checkpoint(run_dir / PREVIOUS_RESUME_FILE, kind="resume")["iteration"] == 40
    (run_dir / RESUME_FILE).write_bytes(os.urandom(4096))
    (run_dir / "checkpoints" / "eval_0000060.pt.x1.tmp").write_bytes(b"half a checkpoint")  # a kill mid-write
    train(run_dir, resume=True, progress=False)
    assert "truncated or corrupt" in caplog.text and "resuming from the previous one" in caplog.text
    assert "at iteration 40" in caplog.text
    assert not list(run_dir.rglob("*.tmp"))
    assert run_metrics(run_dir) == run_metrics(reference)
    assert learner_diff(list_eval_checkpoints(run_dir)[240], list_eval_checkpoints(reference)[240]) == []


def test_another_runs_checkpoint_is_refused_by_resume_and_evaluate(tmp_path, reference):
    run_dir = tmp_path / "run"
    train(run_dir, short_config("train.iterations=40"), progress=False)
    path = list_eval_checkpoints(run_dir)[40]
    data = load_checkpoint(path, kind="evaluation")
    data["config"]["seed"] = 7  # as if copied from another run
    save_checkpoint(path, {k: v for k, v in data.items() if k not in ("format", "version", "kind", "architecture")},
                    kind="evaluation", architecture=data["architecture"])
    with pytest.raises(CheckpointError, match="differ in seed"):
        check_evaluation_checkpoint(path, short_config("train.iterations=40"))
    del data["config"]["world"]["render"]["hand_texture"]  # written before that setting existed: its default
    data["config"]["seed"] = short_config().seed
    save_checkpoint(path, {k: v for k, v in data.items() if k not in ("format", "version", "kind", "architecture")},
                    kind="evaluation", architecture=data["architecture"])
    assert check_evaluation_checkpoint(path, short_config("train.iterations=40"))
    data["config"]["world"]["render"]["no_longer_a_setting"] = 1
    save_checkpoint(path, {k: v for k, v in data.items() if k not in ("format", "version", "kind", "architecture")},
                    kind="evaluation", architecture=data["architecture"])
    with pytest.raises(CheckpointError, match="cannot read"):
        check_evaluation_checkpoint(path, short_config("train.iterations=40"))
    foreign = list_eval_checkpoints(reference)[240]
    with pytest.raises(CheckpointError, match="differ in train.iterations"):
        check_evaluation_checkpoint(foreign, short_config("train.iterations=40"))


def test_a_run_that_cannot_start_leaves_no_folder(tmp_path):
    cfg = short_config('world.textures.source="folder"', f'world.textures.dir="{tmp_path / "no-such-folder"}"')
    with pytest.raises(Exception, match="no-such-folder"):
        train(tmp_path / "run", cfg, progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("make, args, message", [
    (lambda d: d.joinpath("file").write_text("x"), ["train", "--out", "{d}/file"], "is a file, not a run folder"),
    (lambda d: None, ["train", "--out", "{d}/r", "--set", "train.divergence_limit=nan"], "must be a finite number"),
    (lambda d: d.joinpath("c.yaml").write_text("- 1\n"), ["config", "--config", "{d}/c.yaml"], "must be a table"),
    (lambda d: (d / "r" / "checkpoints").mkdir(parents=True) or (d / "r" / "config.toml").write_text("")
     or (d / "r" / "checkpoints" / "eval_0000000.pt").write_bytes(os.urandom(100)),
     ["evaluate", "{d}/r", "--trajectories", "1", "--length", "5"], "truncated or corrupt and cannot be read"),
])
def test_expected_failures_are_one_line_and_exit_2(tmp_path, capsys, make, args, message):
    make(tmp_path)
    assert main([a.format(d=tmp_path) for a in args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and "weights_only" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_study_run_that_fails_on_a_corrupt_checkpoint_is_one_line(tmp_path, capsys, train_killed_at):
    from pursuit.experiments.study import grid, run_folder, study_config

    study = study_config("smoke", ['architectures=["predictive"]'])
    spec = grid(study)[0]
    run_dir = run_folder(tmp_path, spec)
    train_killed_at(train, run_dir, spec.config, progress=False, at=35)  # a resume checkpoint at 30, none before it
    (run_dir / RESUME_FILE).write_bytes(os.urandom(1000))
    code = main(["reproduce", "--out", str(tmp_path), "--scale", "smoke", "--set", 'architectures=["predictive"]',
                 "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 2, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("pursuit: checkpoint error: study run") and "truncated or corrupt" in last
    assert "Traceback" not in err


@pytest.mark.parametrize(("bad", "message"), [(float("nan"), "actor weights became NaN or infinite"),
                                             (float("-inf"), "actor weights became NaN or infinite"),
                                             (-2e6, r"actor weights diverged \(\|value\| = 2e\+06 > 1e\+06\)"),
                                             (None, None)])
def test_check_finite_names_the_first_bad_quantity(bad, message):
    import re
    from types import SimpleNamespace

    import torch

    from pursuit.learn.loop import TrainConfig, check_finite

    theta = torch.ones(1, 2, 50)
    if bad is not None:
        theta[0, 1, 7] = bad
    st = SimpleNamespace(nac=SimpleNamespace(theta=theta, critic=torch.ones(1, 9)))
    decision = SimpleNamespace(phi_v=torch.ones(1, 4), reward=torch.ones(1), td_error=torch.zeros(1))
    found = check_finite(TrainConfig(divergence_limit=1e6), st, decision)
    assert found is None if message is None else re.fullmatch(message, found)
