"""The pure parts of ``pursuit diagnose``: slip read-out R², reward against slip, the window table and its plot."""

import json

import numpy as np
import pytest

from pursuit.experiments.controller_diagnostics import (
    diagnose,
    format_report,
    realised_returns,
    return_fit,
    reward_vs_slip,
    ridge_r2,
)


def test_ridge_r2_high_for_a_linear_read_out_and_low_for_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 30))
    y = np.c_[x @ rng.normal(size=30) + 0.1 * rng.normal(size=2000), rng.normal(size=2000)]
    for folds in (0, 5):  # one split, or every sample predicted from the other folds
        r2 = ridge_r2(x, y, folds=folds)
        assert r2[0] > 0.95 and abs(r2[1]) < 0.05


def test_realised_returns_sum_the_discounted_differential_rewards_that_follow():
    reward = np.array([9.0, 1.0, 2.0, 4.0])  # reward[0] is the step before: not part of any return
    g = realised_returns(reward, discount=0.5, average_reward=1.0)
    assert g.tolist() == [0.0 + 0.5 * 1.0 + 0.25 * 3.0, 1.0 + 0.5 * 3.0, 3.0]


def test_return_fit_tells_a_critic_that_knows_the_value_from_one_that_does_not():
    # i.i.d. states, r(t + 1) = w·f(s_t) + noise: V(s) = w·f(s) − J exactly (the next state's value averages 0)
    rng = np.random.default_rng(1)
    f = rng.normal(size=(3000, 8))
    w = rng.normal(size=8)
    reward = np.r_[0.0, f[:-1] @ w + 0.5 * rng.normal(size=2999)]
    true_value = f @ w
    good = return_fit([f], [true_value], [reward], discount=0.3, average_reward=0.0)
    zero = return_fit([f], [np.zeros(3000)], [reward], discount=0.3, average_reward=0.0)
    assert good["critic_return_r2"] > 0.8 and good["critic_return_corr"] > 0.9
    assert zero["critic_return_r2"] <= 0.0 and np.isnan(zero["critic_return_corr"])
    assert good["linear_return_r2"] > 0.8  # the ceiling is the features'
    assert good["n_samples"] == 3000 - 1 - 6  # 0.3^6 < 1e-3: the truncated tail is dropped
    # a return that depends on |slip| only: the quadratic slip terms explain it, linear features of the slip do not
    slip = rng.normal(size=(3000, 2))
    by_slip = np.r_[0.0, -np.linalg.norm(slip[:-1], axis=1)]
    fit = return_fit([slip], [np.zeros(3000)], [by_slip], discount=0.0, average_reward=0.0, slips=[slip])
    assert fit["slip_return_r2"] > 0.99 and fit["linear_return_r2"] < 0.05 and fit["features_and_slip_return_r2"] > 0.99
    # the slip after the action decides the return: the action's terms explain what the slip alone does not
    acc = rng.choice([-0.8, 0.0, 0.8], size=(3000, 2))
    by_action = np.r_[0.0, -np.linalg.norm(slip[:-1] - acc[:-1], axis=1)]
    fit = return_fit([slip], [np.zeros(3000)], [by_action], 0.0, 0.0, slips=[slip], accelerations=[acc])
    assert fit["slip_and_action_return_r2"] > 0.99 and fit["slip_return_r2"] < 0.9
    # ξ = 0 and V = 0: δ_t = r(t+1), which the action decides as much as the return; the features (the slip) do not
    assert abs(fit["td_action_r2"] - (fit["slip_and_action_return_r2"] - fit["slip_return_r2"])) < 1e-9
    assert fit["td_state_r2"] < 0.05 and fit["td_sd"] > 0
    with pytest.raises(ValueError, match="discount"):
        return_fit([f], [true_value], [reward], discount=1.0, average_reward=0.0)
    with pytest.raises(ValueError, match="too few"):
        return_fit([f[:12]], [true_value[:12]], [reward[:12]], discount=0.3, average_reward=0.0)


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


def test_the_report_prints_the_critics_figures():
    critic = {"discount": 0.3, "n_samples": 1968, "critic_return_r2": 0.16, "critic_return_corr": 0.645,
              "linear_return_r2": 0.441, "slip_return_r2": 0.336, "features_and_slip_return_r2": 0.452,
              "slip_and_action_return_r2": 0.354, "return_mean": 0.18, "return_sd": 0.236, "value_mean": 0.061,
              "td_mean": 0.084, "td_sd": 0.162, "td_state_r2": 0.009, "td_action_r2": 0.173}
    text = format_report({"windows": [], "plot": "p.png", "critic": critic})
    assert "R² 0.160 (correlation 0.645)" in text and "on the slip's and the action's 0.354" in text
    assert "that the action decides 0.173 (the actor's signal)" in text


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
