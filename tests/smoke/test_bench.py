"""`pursuit bench --trials`: independent trials at once, beside one alone."""

from pursuit.bench import bench_trials
from pursuit.cli import main


def test_bench_trials_reports_per_trial_iteration_beside_a_single_trial():
    row = bench_trials("pybullet", 2, n_steps=3)
    assert row["trials"] == 2
    assert row["single_trial_iteration_ms"] > 0 and row["trial_iteration_ms"] > 0
    assert row["world_ms"] > 0 and row["learner_ms"] > 0 and row["speedup"] > 0


def test_bench_refuses_zero_trials(capsys):
    assert main(["bench", "--trials", "0", "--parts", "world"]) == 2
    assert "--trials must be at least 1" in capsys.readouterr().err
