"""The pure parts of ``pursuit diagnose``: slip read-out R², reward against slip, the window table and its plot."""

import json

import numpy as np

from pursuit.experiments.controller_diagnostics import diagnose, format_report, reward_vs_slip, ridge_r2


def test_ridge_r2_high_for_a_linear_read_out_and_low_for_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 30))
    y = np.c_[x @ rng.normal(size=30) + 0.1 * rng.normal(size=2000), rng.normal(size=2000)]
    r2 = ridge_r2(x, y)
    assert r2[0] > 0.95 and abs(r2[1]) < 0.05


def test_reward_vs_slip_bins_by_magnitude():
    slip = np.array([[0.05, 0.0], [0.0, 0.15], [0.3, 0.3], [2.0, 0.0]])
    bins = reward_vs_slip(np.array([-0.1, -0.2, -0.4, -1.0]), slip)
    assert [(b["slip_low"], b["n"], b["reward"]) for b in bins] == [(0, 1, -0.1), (0.1, 1, -0.2), (0.4, 1, -0.4),
                                                                    (1.6, 1, -1.0)]


def test_diagnose_windows_only(tmp_path):
    rows = [{"iteration": 500 * (i + 1), "session_type": 1, "rmse": 0.5, "gain_pan": 0.1 * i, "dark_kl": 1.0 / (i + 1)}
            for i in range(4)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = diagnose(tmp_path, features=False)
    assert [w["gain_pan"] for w in out["windows"]] == [0.0, 0.1, 0.2, 0.30000000000000004]
    assert np.isnan(out["windows"][0]["logit_sd_visual"])  # a column the run did not log
    assert out["windows"][1]["dark_kl"] == 0.5  # the policy for the dark's KL from the sighted one, plotted
    assert (tmp_path / "diagnostics.png").stat().st_size > 0 and "2000" in format_report(out)


def test_diagnose_runs_with_the_runs_own_thread_count(tmp_path):
    """Analyses side by side must not oversubscribe the cores: the command takes train.threads from the run."""
    import torch

    from pursuit.cli import main

    (tmp_path / "config.toml").write_text("[train]\nthreads = 1\n")
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"iteration": 500, "session_type": 1, "rmse": 0.5}) + "\n")
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        assert main(["diagnose", str(tmp_path), "--no-features"]) == 0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)
