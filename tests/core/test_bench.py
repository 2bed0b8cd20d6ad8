"""`pursuit bench --trials`: independent trials at once (processes, batched, batched with world processes),
beside one alone, all through the real training loop."""

import math

import torch

from pursuit.bench import bench_trials
from pursuit.bench_report import format_trials
from pursuit.cli import main
from pursuit.experiments.study import TINY_LEARNER


def test_bench_trials_reports_per_trial_iteration_beside_a_single_trial():
    # the tiny learner: the test checks the three modes and the report, not a paper-size time
    result = bench_trials("pybullet", 2, n_steps=3, overrides=TINY_LEARNER)
    row = result["full"]
    assert result["trials"] == 2 and row["single_trial_iteration_ms"] > 0
    assert set(row["modes"]) == {"processes", "batched", "batched_world_processes"}
    for mode in row["modes"].values():
        assert mode["trial_iteration_ms"] > 0 and mode["learner_ms"] > 0 and mode["world_ms"] >= 0
        assert mode["speedup"] > 0
    hidden = row["modes"]["batched_world_processes"]["world_hidden"]
    assert math.isfinite(hidden) and hidden <= 1.0  # a share of the worlds' work: at most all of it is hidden
    lines = format_trials("pybullet", result)
    assert len(lines) == 4 and f"world hidden {hidden:.0%}" in lines[3]


def test_bench_refuses_zero_trials_and_unknown_forms(capsys):
    assert main(["bench", "--trials", "0", "--parts", "world"]) == 2
    assert "--trials must be at least 1" in capsys.readouterr().err
    assert main(["bench", "--trials", "2", "--forms", "half", "--parts", "world"]) == 2
    assert "--forms takes full and/or span" in capsys.readouterr().err


def test_a_world_process_takes_the_render_off_the_training_limit():
    from pursuit.bench import _add_limits
    from pursuit.bench_report import format_report

    report = {"machine": {"matmul_square_gflops": 100.0, "matmul_encoder_shape_gflops": 100.0, "torch_threads": 1},
              "world": {"mujoco": {"render_window_ms": 2.0}},
              "training": {"mujoco": {"backend": "mujoco", "world_processes": False, "iteration_ms": 30.0},
                           "mujoco, world process": {"backend": "mujoco", "world_processes": True, "iteration_ms": 25.0},
                           "pybullet": {"error": "no display"}}}
    _add_limits(report)
    plain, piped = report["training"]["mujoco"], report["training"]["mujoco, world process"]
    assert math.isclose(plain["limit_ms"] - piped["limit_ms"], 2.0)  # the render, hidden behind the learner
    assert math.isclose(piped["ratio_to_limit"], 25.0 / piped["limit_ms"])
    text = format_report(report)
    assert "training mujoco, world process: iteration_ms 25.00" in text and "training pybullet: unavailable" in text


def test_bench_world_times_a_texture_change():
    from pursuit.bench import bench_world
    from pursuit.world.scene import WorldConfig

    out = bench_world("mujoco", n_steps=2, n_textures=2)
    assert out["texture_change_ms"] > 0 and out["env_step_ms"] > 0 and out["render_window_ms"] > 0
    per_it = out["texture_change_ms"] / WorldConfig().schedule.reset_it  # one change per reset period
    assert out["texture_change_ms_per_it"] == per_it


def test_the_training_limit_follows_the_settings_the_bench_is_given():
    """``pursuit bench --set``: the limit is the arithmetic of the learner that is timed (here the PCA-reduced
    stage-2 input, which at k = 1024 is the full form's arithmetic and shrinks with k)."""
    from pursuit.bench import _add_limits
    from pursuit.encoder.cost import encoder_flops
    from pursuit.encoder.pathway import EncoderConfig
    from pursuit.encoder.stage2 import Stage2Config

    def limit(*overrides):
        report = {"machine": {"matmul_encoder_shape_gflops": 100.0}, "world": {"mujoco": {"render_window_ms": 2.0}},
                  "training": {"mujoco": {"backend": "mujoco", "world_processes": False, "iteration_ms": 30.0}}}
        _add_limits(report, overrides)
        return report["training"]["mujoco"]["limit_ms"]

    full = encoder_flops(EncoderConfig())
    assert encoder_flops(EncoderConfig(stage2=Stage2Config(pca_dim=1024))) == full
    assert math.isclose(limit(), full / 1e8 + 2.0)  # FLOP at 100 GFLOP/s, in ms, plus the render
    assert limit("learner.encoder.stage2.pca_dim=256") < limit("learner.encoder.stage2.pca_dim=512") < limit()


def test_the_op_recorder_counts_gemms_views_and_the_bytes_of_the_other_operators():
    import torch

    from pursuit.encoder.cost import OpRecorder

    x = torch.randn(100, 100)  # 40 kB
    recorder = OpRecorder()
    with recorder:
        y = (x @ x).t().contiguous() + 1  # a GEMM, a view, a copy (reads and writes 40 kB), an add (the same)
        y.add_(x)  # reads y and x, writes y
    assert [(g.batch, g.m, g.k, g.n) for g in recorder.gemms] == [(1, 100, 100, 100)]
    assert list(recorder.gemm_s) == recorder.gemms and recorder.gemm_s[recorder.gemms[0]] > 0  # timed where it ran
    assert recorder.n_views == 1 and recorder.n_ops == 3
    assert recorder.bytes == (2 + 2 + 3) * 40_000


def test_the_evicted_rate_times_the_recorded_shape_and_layout(monkeypatch, tmp_path):
    """The rate from memory times the product with the recorded shape and layout; the cache it empties is the
    largest that sysfs reports (the default where it reports none)."""
    from pursuit.encoder import cost

    gemm = cost.Gemm(2, 8, 16, 4, (128, 1, 8), (64, 4, 1))  # a transposed first factor
    product = cost._product(gemm, torch.device("cpu"))
    a, b = product.args
    assert a.shape == (2, 8, 16) and a.stride() == gemm.a_strides and b.stride() == gemm.b_strides
    assert cost._gemm_of(torch.ops.aten.bmm.default, (a, b)) == gemm and product().shape == (2, 8, 4)
    rate = cost.gemm_evicted_rate(gemm, n_iter=3)
    assert 0 < rate["median"] <= rate["best"] < float("inf")
    for name, text in (("index0", "48K"), ("index2", "512K"), ("index3", "32768K"), ("index4", "odd")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "size").write_text(text + "\n")
    monkeypatch.setattr(cost.glob, "glob", lambda pattern: sorted(str(p) for p in tmp_path.glob("index*/size")))
    assert cost.last_level_cache_bytes() == 32 * 2**20
    monkeypatch.setattr(cost.glob, "glob", lambda pattern: [])
    assert cost.last_level_cache_bytes(default=123) == 123


def test_training_ops_record_whole_iterations_and_set_the_training_limit():
    """The recording spans whole iterations and no window's end (every GEMM shape runs a whole number of times
    per iteration), and the training row's limit is the recorded GEMMs' limit plus the render."""
    from pursuit.bench import _add_limits, training_ops
    from pursuit.experiments.study import TINY_LEARNER

    ops = training_ops("pybullet", TINY_LEARNER)
    assert ops["gemms"] and all(g["per_iteration"] == round(g["per_iteration"]) for g in ops["gemms"])
    assert math.isclose(ops["gemm_limit_ms"], sum(g["mflop"] * g["per_iteration"] / g["best_gflops"]
                                                  for g in ops["gemms"]))
    assert ops["ops"] > 0 and ops["views"] > 0 and ops["op_mbytes"] > 0
    # the same GEMMs timed in the loop: the total is their time per iteration, each shape's rate its share of it
    in_loop_s = sum(g["mflop"] * g["per_iteration"] / g["in_loop_gflops"] for g in ops["gemms"])
    assert math.isclose(ops["gemm_in_loop_ms"], in_loop_s) and all(g["in_loop_gflops"] > 0 for g in ops["gemms"])
    expected_floor = (ops["ops"] * ops["op_us"] + ops["views"] * ops["view_us"]) / 1e3 + ops["op_mbytes"] / ops["cache_gbps"]
    assert math.isclose(ops["floor_ms"], expected_floor)
    report = {"machine": {"matmul_encoder_shape_gflops": 100.0}, "world": {"pybullet": {"render_window_ms": 2.0}},
              "training": {"pybullet": {"backend": "pybullet", "world_processes": False, "iteration_ms": 30.0}},
              "training_ops": {"pybullet": ops}}
    _add_limits(report, TINY_LEARNER)
    row = report["training"]["pybullet"]
    assert math.isclose(row["limit_ms"], ops["gemm_limit_ms"] + 2.0)
    assert math.isclose(row["ratio_to_limit_and_floor"], 30.0 / (row["limit_ms"] + ops["floor_ms"]))
    evicted = sum(g["mflop"] * g["per_iteration"] / g["evicted_gflops"] for g in ops["gemms"])
    assert all(g["evicted_gflops"] > 0 for g in ops["gemms"]) and math.isclose(ops["gemm_evicted_limit_ms"], evicted)
    assert math.isclose(row["ratio_to_evicted_limit_and_floor"], 30.0 / (evicted + 2.0 + ops["floor_ms"]))


def test_the_trials_limit_takes_the_recorded_gemms_for_the_full_form_at_one_thread():
    from pursuit.bench import _add_trial_limits

    def rows(threads: int) -> dict:
        mode = {"trial_iteration_ms": 10.0}
        report = {"machine": {"torch_threads": threads}, "world": {"mujoco": {"render_window_ms": 2.0}},
                  "training_ops": {"mujoco": {"gemm_limit_ms": 9.0}},
                  "trials": {"mujoco": {"trials": 2, "cores": 2, "full": {"modes": {"processes": dict(mode)}},
                                        "span": {"modes": {"processes": dict(mode)}}}}}
        _add_trial_limits(report)
        return {form: report["trials"]["mujoco"][form] for form in ("full", "span")}

    def limit(row: dict) -> float:
        return row["modes"]["processes"]["limit_ms"]

    one = rows(1)
    assert math.isclose(limit(one["full"]), (9.0 + 2.0) / 2)  # the recorded GEMMs plus the render, two at once
    assert math.isclose(one["full"]["limit_single_rate_ms"], (one["full"]["arithmetic_ms_1_thread"] + 2.0) / 2)
    # another form, or rates recorded at two threads: the counted arithmetic at the one-thread probe instead
    two = rows(2)
    for row in (one["span"], two["full"]):
        assert math.isclose(limit(row), (row["arithmetic_ms_1_thread"] + 2.0) / 2)
        assert "limit_single_rate_ms" not in row
