"""The report's verdicts need a difference beyond its uncertainty, and the report states its scale."""

import math

from pursuit.experiments.study import study_config
from pursuit.reports.study_report import _frequency_claims, _less, _verdict, scale_statement


def test_a_difference_within_its_standard_error_is_inconclusive():
    n = {"a": 0.50, "a_sem": 0.02, "b": 0.52, "b_sem": 0.02, "c": 0.70, "c_sem": 0.02}
    assert _less(n, "a", "b") is None  # 0.02 apart, combined s.e. 0.028
    assert _less(n, "a", "c") is True and _less(n, "c", "a") is False
    assert _verdict([_less(n, "a", "c")]) == "agrees"
    assert _verdict([_less(n, "c", "a")]) == "disagrees"
    assert _verdict([_less(n, "a", "c"), None]) == "inconclusive"
    assert _verdict([False], [True]) == "partly"


def test_round_off_differences_and_one_trial_are_inconclusive():
    # all three conditions with the same gain to 1e-10, as a one-trial smoke study measured
    n = {f"{c}/2/{k}": v for c in ("vision_proprio", "vision", "proprio")
         for k, v in (("gain", 0.103576 + (1e-10 if c == "vision_proprio" else 0)), ("phase_deg", 38.06),
                      ("gain_sem", math.nan), ("phase_deg_sem", math.nan))}
    rows = _frequency_claims(n)
    assert [r["verdict"] for r in rows] == ["inconclusive", "inconclusive", "inconclusive"]
    assert "one trial" in rows[0]["ours"]
    n = {k: (0.0 if k.endswith("_sem") else v) for k, v in n.items()}  # no uncertainty given: round-off only
    assert _frequency_claims(n)[0]["verdict"] == "inconclusive"


def test_the_report_states_its_scale():
    assert "reduced study" in scale_statement(study_config("smoke"))
    assert "60 training iterations per run (0.0% of the paper's 400,000)" in scale_statement(study_config("smoke"))
    paper = scale_statement(study_config("paper"))
    assert "400,000 training iterations per run (100.0%" in paper and "reduced" not in paper
