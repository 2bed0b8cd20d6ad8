"""End to end: a short real training run, its exact resumption, and evaluation."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from pursuit.config import ConfigError, apply_overrides
from pursuit.experiments.study import TINY_LEARNER
from pursuit.learn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from pursuit.learn.run import RESUME_FILE, branch_world_seed, list_eval_checkpoints
from pursuit.learn.run_config import RunConfig
from pursuit.learn.train import train, train_trials

SHORT = [
    "world.schedule.session_it=60", "world.schedule.reset_it=30",
    "train.iterations=120", "train.eval_every_it=60", "train.resume_every_it=40", "train.log_every_it=20",
    "train.controller_start_it=20",
    "learner.encoder.stage2.warmup_it=10", "learner.encoder.stage2.burnin_it=10",
    # the tiny learner: these runs test the loop's plumbing, not what it learns, and the paper's sizes made this file
    # and test_run_safety.py 3.3 x slower (docs/speed.md, "A tiny learner"); PAPER_SIZE puts the paper's back (one
    # end-to-end run keeps them)
    *TINY_LEARNER,
]
_PAPER = RunConfig().learner  # the defaults are the paper's sizes
PAPER_SIZE = (f"learner.encoder.stage1_nodes={_PAPER.encoder.stage1_nodes}",
              f"learner.encoder.stage2.n_nodes={_PAPER.encoder.stage2.n_nodes}",
              f"learner.encoder.stage2.pca_dim={_PAPER.encoder.stage2.pca_dim}",
              f"learner.encoder.sparse.n_atoms={_PAPER.encoder.sparse.n_atoms}",
              f"learner.controller.actor.n_visual={_PAPER.controller.actor.n_visual}")


def short_config(*extra) -> RunConfig:
    return apply_overrides(RunConfig(), SHORT + list(extra))


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """``uninterrupted(*extra, seed=0)``: the folder of ``short_config(*extra)`` with that seed trained without a
    stop. Each is trained once per module and shared, read-only, by the tests that compare against it."""
    runs = {}

    def get(*extra, seed=0):
        if (extra, seed) not in runs:
            cfg = replace(short_config(*extra), seed=seed)
            runs[extra, seed] = train(tmp_path_factory.mktemp("uninterrupted") / "run", cfg, progress=False)
        return runs[extra, seed]

    return get


@pytest.mark.parametrize("extra", [PAPER_SIZE, ("learner.visual_norm.whiten_every=25",), ("learner.encoder.stage2.pca_dim=0",),
                                   ("learner.controller.actor_rule=expected",)],
                         ids=["paper_size", "whiten_often", "stage2_full_form", "expected_rule"])
def test_resume_equals_uninterrupted(tmp_path, extra, train_killed_at, uninterrupted, learner_diff, run_metrics):
    """Killed between checkpoints and resumed: the same metrics and final state, bit for bit (also with the whitener
    recomputed several times on either side of the kill)."""
    cfg, a = short_config(*extra), uninterrupted(*extra)
    train_killed_at(train, tmp_path / "b", cfg, progress=False, at=97)  # killed between checkpoints (last one at 80)
    assert not (tmp_path / "b" / "checkpoints" / "eval_0000120.pt").exists()
    train(tmp_path / "b", resume=True, progress=False)
    assert run_metrics(a) == run_metrics(tmp_path / "b")
    final = "checkpoints/eval_0000120.pt"
    assert learner_diff(a / final, tmp_path / "b" / final) == []
    assert sorted(list_eval_checkpoints(a)) == [0, 60, 120]


def test_a_run_killed_during_stage_2s_burn_in_resumes_exactly(tmp_path, train_killed_at, uninterrupted, learner_diff,
                                                             run_metrics):
    """The burn-in's half-summed moments (in the raw input's coordinates: 100 + 2N, 228 for the tiny learner's 64
    stage-1 nodes) travel in the resume checkpoint: killed after the checkpoint at iteration 15, inside the burn-in
    (iterations 10-19), the run resumes bit for bit."""
    extra = ("train.iterations=40", "train.eval_every_it=40", "train.log_every_it=5", "train.resume_every_it=15")
    cfg, a = short_config(*extra), uninterrupted(*extra)
    train_killed_at(train, tmp_path / "b", cfg, progress=False, at=17)
    cov = load_checkpoint(tmp_path / "b" / RESUME_FILE, kind="resume")["learner"]["encoder"]["stage2"]["cov"]
    r_dim = 100 + 2 * cfg.learner.encoder.stage1_nodes
    assert cov.shape == (2, r_dim, r_dim) and cov.abs().sum() > 0
    train(tmp_path / "b", resume=True, progress=False)
    assert run_metrics(a) == run_metrics(tmp_path / "b")
    assert learner_diff(a / RESUME_FILE, tmp_path / "b" / RESUME_FILE, kind="resume") == []


def test_metrics_are_finite_and_learning_happens(uninterrupted):
    run = uninterrupted()
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == list(range(20, 121, 20))
    for r in rows:
        assert all(np.isfinite(v) for v in r.values())
    first = load_checkpoint(run / "checkpoints" / "eval_0000000.pt", kind="evaluation")
    last = load_checkpoint(run / "checkpoints" / "eval_0000120.pt", kind="evaluation")
    assert not torch.equal(first["learner"]["nac"]["theta"], last["learner"]["nac"]["theta"])


def test_resume_rejects_foreign_and_incompatible_checkpoints(tmp_path):
    cfg = short_config("train.iterations=40")
    train(tmp_path / "r", cfg, progress=False)
    path = tmp_path / "r" / RESUME_FILE
    data = load_checkpoint(path, kind="resume")
    save_checkpoint(path, {k: v for k, v in data.items() if k not in ("format", "version", "kind", "architecture")},
                    kind="resume", architecture="sparse_coding")
    with pytest.raises(CheckpointError, match="architecture 'sparse_coding'"):
        train(tmp_path / "r", resume=True, progress=False)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        train(tmp_path / "r", resume=True, progress=False)


def test_divergence_stops_with_a_clear_message_and_keeps_checkpoints(tmp_path, monkeypatch):
    import pursuit.learn.train as train_mod
    from pursuit.learn.train import DivergenceError

    real = train_mod.learner_decide
    calls = {"n": 0}

    def poisoned(*args, **kw):
        decision, finish = real(*args, **kw)
        calls["n"] += 1
        if calls["n"] == 55:  # after the resume checkpoint at 40
            decision.td_error[:] = float("nan")
        return decision, finish

    monkeypatch.setattr(train_mod, "learner_decide", poisoned)
    with pytest.raises(DivergenceError, match="iteration 54: TD error became NaN"):
        train(tmp_path / "r", short_config(), progress=False)
    assert load_checkpoint(tmp_path / "r" / RESUME_FILE, kind="resume")["iteration"] == 40


# ------------------------------------------ several trials trained together in one process (train_trials)
@pytest.mark.parametrize(("groups", "world_processes"), [(1, False), (2, True)], ids=["one-batch", "world-processes"])
def test_trials_trained_together_equal_trials_trained_alone(tmp_path, groups, world_processes, train_killed_at,
                                                           uninterrupted, learner_diff, run_metrics):
    seeds = (5, 6)
    cfgs = [replace(short_config(), seed=seed) for seed in seeds]
    together = [tmp_path / "together" / f"t{i}" for i in range(2)]
    kw = dict(progress=False, groups=groups, world_processes=world_processes)
    train_killed_at(train_trials, together, cfgs, at=97, **kw)  # killed between checkpoints (last one at 80)
    train_trials(together, resume=True, **kw)
    for i, seed in enumerate(seeds):
        alone = uninterrupted(seed=seed)
        assert run_metrics(together[i]) == run_metrics(alone)
        evals = list_eval_checkpoints(alone)
        assert sorted(evals) == sorted(list_eval_checkpoints(together[i])) == [0, 60, 120]
        for it, path in evals.items():
            assert learner_diff(list_eval_checkpoints(together[i])[it], path) == [], (i, it)
        assert learner_diff(together[i] / RESUME_FILE, alone / RESUME_FILE, kind="resume") == [], i
    assert run_metrics(together[0]) != run_metrics(together[1])  # two different trials, not one trial twice


def test_one_trial_learning_while_its_world_renders_equals_the_plain_loop(tmp_path, uninterrupted, learner_diff,
                                                                          run_metrics):
    """B = 1 with a world process: the world renders t+1 while the learner's updates of t run (docs/speed.md)."""
    run = tmp_path / "piped"
    train_trials([run], [replace(short_config(), seed=5)], progress=False, world_processes=True)
    alone = uninterrupted(seed=5)
    assert run_metrics(run) == run_metrics(alone)
    assert learner_diff(run / RESUME_FILE, alone / RESUME_FILE, kind="resume") == []


def test_trials_together_must_differ_only_in_the_seed(tmp_path):
    a = short_config()
    b = replace(a, seed=1, train=replace(a.train, iterations=60))
    with pytest.raises(ConfigError, match="train.iterations"):
        train_trials([tmp_path / "a", tmp_path / "b"], [a, b], progress=False)
    with pytest.raises(ConfigError, match="distinct seeds"):
        train_trials([tmp_path / "c", tmp_path / "d"], [a, a], progress=False)


# ------------------------------------------------- a branch: a new run from another run's evaluation checkpoint
def test_a_branch_starts_from_its_source_checkpoint_and_resumes_exactly(tmp_path, train_killed_at, uninterrupted,
                                                                       learner_diff, run_metrics):
    """From the source's learner at 60 with a changed setting: its first checkpoint is the source's, its meta.json
    says where it came from, its world runs on fresh streams, and a killed branch resumes exactly.
    The source has computed its whiteners, whose sizes a fresh learner does not have yet."""
    source = uninterrupted("learner.visual_norm.whiten_every=25")
    cfg = short_config("learner.visual_norm.whiten_every=25", "learner.controller.actor_step_half_life=20")
    branch = [(source, 60)]
    train_trials([tmp_path / "a"], [cfg], progress=False, branch_from=branch)
    evals = list_eval_checkpoints(tmp_path / "a")
    assert sorted(evals) == [60, 120]
    assert learner_diff(evals[60], list_eval_checkpoints(source)[60]) == []
    assert "nac.theta" in learner_diff(evals[120], list_eval_checkpoints(source)[120])
    world = json.loads(load_checkpoint(tmp_path / "a" / RESUME_FILE, kind="resume")["world"])
    assert world["seed"] == branch_world_seed(0, 60) != 0  # fresh streams, not a replay of the source's
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())["branched_from"]
    assert meta == {"run": str(source), "iteration": 60,
                    "changed_settings": ["learner.controller.actor_step_half_life"]}
    assert [json.loads(x)["iteration"] for x in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()] == [
        80, 100, 120]
    train_killed_at(train_trials, [tmp_path / "b"], [cfg], progress=False, branch_from=branch, at=97)
    train(tmp_path / "b", resume=True, progress=False)
    assert run_metrics(tmp_path / "a") == run_metrics(tmp_path / "b")
    assert learner_diff(evals[120], list_eval_checkpoints(tmp_path / "b")[120]) == []


def test_a_branch_names_what_is_wrong_and_leaves_no_folder(tmp_path, uninterrupted):
    source = uninterrupted()
    for point, cfg, message in [
        ((source, 50), short_config(), "evaluation checkpoints are at 0, 60, 120"),
        ((source, 120), short_config(), "must train further: train.iterations is 120"),
        ((tmp_path / "nothing", None), short_config(), "holds no config.toml"),
        ((source, 60), short_config("learner.encoder.architecture=\"sparse_coding\""), "architecture"),
        ((source, 60), short_config("learner.controller.actor.n_hidden_visual=20"), "change the learner's shapes"),
    ]:
        with pytest.raises((ConfigError, CheckpointError), match=message):
            train_trials([tmp_path / "b"], [cfg], progress=False, branch_from=[point])
        assert not (tmp_path / "b").exists()


def test_an_actor_that_does_not_fit_the_encoders_features_is_refused_by_name():
    """φ_v has 2 × stage-2 nodes entries (2 × atoms for sparse coding); an actor of another width is a config
    error naming both settings, not a shape error deep in the first step."""
    with pytest.raises(ConfigError, match=r"actor\.n_visual = 32, but the encoder gives 512 .*stage2\.n_nodes"):
        short_config("learner.encoder.stage2.n_nodes=256")
    with pytest.raises(ConfigError, match="gives 64 visual features"):
        short_config('learner.encoder.architecture="sparse_coding"', "learner.encoder.sparse.n_atoms=32")
    assert short_config(*PAPER_SIZE).learner.controller.actor.n_visual == 512


def test_the_critic_report_drives_a_real_checkpoint_and_fits_its_returns(uninterrupted):
    from pursuit.experiments.controller_diagnostics import critic_report

    out = critic_report(uninterrupted(), n_trajectories=2, length_it=30)
    assert out["iteration"] == 120 and out["n_samples"] == 2 * (30 - 2 - 6)  # T − 1 steps, minus the tail of 0.3⁶
    keys = ("critic_return_r2", "critic_return_corr", "linear_return_r2", "return_sd", "slip_return_r2",
            "features_and_slip_return_r2", "slip_and_action_return_r2", "td_sd", "td_state_r2", "td_action_r2")
    assert all(np.isfinite(out[k]) for k in keys)

