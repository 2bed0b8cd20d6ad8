"""Benchmarks (``pursuit bench``): ms per iteration per component, beside this machine's own measured float32
matmul throughput, so that figures can be read as ratios to what the hardware allows."""

from __future__ import annotations

import statistics
import time
from typing import Callable

import numpy as np
import torch


def median_ms(fn: Callable[[], object], n: int, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` in ms over ``n`` calls (after ``warmup`` calls)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def matmul_gflops(size: int = 1024, n: int = 20) -> dict[str, float]:
    """Measured float32 matmul throughput (GFLOP/s) with torch's current thread count: square ``size``x``size``,
    and the encoder's dominant shape (the same probe ``bench_encoder`` divides by)."""
    from pursuit.encoder.pathway import matmul_gflops as encoder_shape_gflops

    a, b = torch.randn(size, size), torch.randn(size, size)
    square = 2 * size**3 / (median_ms(lambda: a @ b, n) * 1e-3) / 1e9
    return {"matmul_square_gflops": square, "matmul_encoder_shape_gflops": encoder_shape_gflops(n_iter=n),
            "torch_threads": torch.get_num_threads()}


def bench_world(backend: str, n_steps: int = 100, seed: int = 0) -> dict[str, float]:
    """ms per env step (render + kinematics + senses) and per 110x110 render for one backend."""
    from pursuit.world.render.base import RenderConfig
    from pursuit.world.scene import World, WorldConfig

    cfg = WorldConfig(render=RenderConfig(backend=backend))
    world = World(cfg, seed=seed)
    rng = np.random.default_rng(seed)
    try:
        step_ms = median_ms(lambda: world.step(rng.integers(0, 11, size=2)), n_steps)
        render_ms = median_ms(world.renderer.render_window, n_steps)
        name = type(world.renderer).__name__
    finally:
        world.close()
    return {"backend": name, "env_step_ms": step_ms, "render_window_ms": render_ms}


def run_bench(backends: list[str], n_steps: int, architectures: tuple[str, ...] = ("predictive",),
              parts: tuple[str, ...] = ("world", "encoder", "training"), trials: int = 1) -> dict:
    """All benchmarks; a backend that cannot start is reported with its error instead of numbers.

    ``world``: ms per env step and per render for each backend; ``encoder``: ms per component per architecture
    (paper sizes, learning) and the ratio to the matmul limit; ``training``: ms per training iteration, all
    included, per backend; with ``trials`` > 1 also :func:`bench_trials` per backend.
    """
    report: dict = {"machine": matmul_gflops()}
    if "world" in parts:
        from pursuit.world.scene import WorldConfig, babbling_target_velocity_sd

        report["world"] = {b: _guard(bench_world, b, n_steps) for b in backends}
        sd = babbling_target_velocity_sd(WorldConfig())
        report["babbling_target_velocity_sd_deg"] = {"pan": float(sd[0]), "tilt": float(sd[1]),
                                                     "paper_pan": 0.7337, "paper_tilt": 0.6387}
    if "encoder" in parts:
        from pursuit.encoder.pathway import EncoderConfig, bench_encoder

        report["encoder"] = {a: bench_encoder(EncoderConfig(architecture=a), n_iter=max(10, n_steps // 4))
                             for a in architectures}
    if "training" in parts:
        report["training"] = {b: _guard(bench_training, b, max(20, n_steps // 2)) for b in backends}
        _add_limits(report)
    if trials > 1:
        report["trials"] = {b: _guard(lambda b_, n_: bench_trials(b_, trials, n_), b, max(20, n_steps // 2))
                            for b in backends}
        _add_trial_limits(report)
    return report


def _add_trial_limits(report: dict) -> None:
    """Per trial-iteration limit: one trial's arithmetic at the 1-thread matmul rate plus its render, divided by
    the trials that can run at once (cores)."""
    import os

    from pursuit.encoder.pathway import EncoderConfig, encoder_flops
    from pursuit.encoder.pathway import matmul_gflops as encoder_shape_gflops

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    one_thread = encoder_shape_gflops()
    torch.set_num_threads(threads)
    cores = os.cpu_count() or 1
    arithmetic_ms = encoder_flops(EncoderConfig()) / 1e9 / one_thread * 1e3
    report["machine"]["matmul_encoder_shape_gflops_1_thread"] = one_thread
    for backend, row in report["trials"].items():
        render = report.get("world", {}).get(backend, {}).get("render_window_ms")
        if "trial_iteration_ms" in row and render is not None:
            row["limit_ms"] = (arithmetic_ms + render) / min(row["trials"], cores)
            row["ratio_to_limit"] = row["trial_iteration_ms"] / row["limit_ms"]


def _add_limits(report: dict) -> None:
    """The ratio of each training iteration to its limit: the predictive encoder's arithmetic at the measured
    matmul rate plus the backend's render time."""
    from pursuit.encoder.pathway import EncoderConfig, encoder_flops

    gflops = report["machine"]["matmul_encoder_shape_gflops"]
    arithmetic_ms = encoder_flops(EncoderConfig()) / 1e9 / gflops * 1e3
    for backend, row in report["training"].items():
        render = report.get("world", {}).get(backend, {}).get("render_window_ms")
        if "iteration_ms" in row and render is not None:
            row["limit_ms"] = arithmetic_ms + render
            row["ratio_to_limit"] = row["iteration_ms"] / row["limit_ms"]


def _trial_worker(backend: str, n_steps: int, seed: int, start_event, queue) -> None:
    """One trial of :func:`bench_trials` (a spawned process, one torch thread)."""
    torch.set_num_threads(1)
    start_event.wait()
    t0 = time.perf_counter()
    row = bench_training(backend, n_steps, seed=seed)
    queue.put({**row, "wall_s": time.perf_counter() - t0})


def bench_trials(backend: str, n_trials: int, n_steps: int = 100) -> dict:
    """ms per trial-iteration with ``n_trials`` independent trials run at once, one process and one torch thread
    each (how ``pursuit reproduce`` runs a study), beside the single-trial figure measured the same way.

    Each process times its own steps (median, stage-2 learning included); ``trial_iteration_ms`` is the median
    iteration divided by the number of trials, i.e. the machine's throughput when all trials run together.
    """
    import multiprocessing as mp

    ctx = mp.get_context("spawn")

    def run(n: int) -> list[dict]:
        start, queue = ctx.Event(), ctx.Queue()
        procs = [ctx.Process(target=_trial_worker, args=(backend, n_steps, seed, start, queue)) for seed in range(n)]
        for p in procs:
            p.start()
        start.set()
        rows = [queue.get() for _ in procs]
        for p in procs:
            p.join()
        return rows

    single = run(1)[0]
    rows = run(n_trials)
    iteration_ms = statistics.median(r["iteration_ms"] for r in rows)
    return {"backend": single["backend"], "trials": n_trials, "single_trial_iteration_ms": single["iteration_ms"],
            "iteration_ms_per_process": iteration_ms, "trial_iteration_ms": iteration_ms / n_trials,
            "world_ms": statistics.median(r["world_ms"] for r in rows),
            "learner_ms": statistics.median(r["learner_ms"] for r in rows),
            "speedup": single["iteration_ms"] / (iteration_ms / n_trials)}


def _guard(fn, backend: str, n: int) -> dict:
    try:
        return fn(backend, n)
    except Exception as err:  # noqa: BLE001 - report, don't crash the whole benchmark
        return {"error": f"{type(err).__name__}: {err}"}


def bench_training(backend: str, n_steps: int = 100, seed: int = 0, architecture: str = "predictive") -> dict:
    """ms per training iteration, all included (render, senses, encoder with learning, NAC), split into the
    world's share (kinematics + render + senses) and the learner's share.

    The learner is taken past the stage-2 warm-up and burn-in first, so the timed steps include stage-2 learning.
    """
    from pursuit.config import apply_overrides
    from pursuit.learn.loop import init_learner, learner_step, observation_tensors
    from pursuit.settings import RunConfig
    from pursuit.world.scene import World

    cfg = apply_overrides(RunConfig(), [f'world.render.backend="{backend}"',
                                        f'learner.encoder.architecture="{architecture}"',
                                        "learner.encoder.stage2.warmup_it=0", "learner.encoder.stage2.burnin_it=5"])
    world = World(cfg.world, seed=seed)
    learner = init_learner(cfg.learner, seed)
    step = world.observe()
    world_ms, learner_ms = [], []
    try:
        for i in range(n_steps + 10):
            t0 = time.perf_counter()
            windows, proprio, reset = observation_tensors([step])
            decision, learner = learner_step(cfg.learner, learner, windows, proprio, reset)
            t1 = time.perf_counter()
            step = world.step(decision.actions[0])
            t2 = time.perf_counter()
            if i >= 10:  # past the burn-in
                learner_ms.append((t1 - t0) * 1e3)
                world_ms.append((t2 - t1) * 1e3)
    finally:
        world.close()
    w, lr = statistics.median(world_ms), statistics.median(learner_ms)
    return {"backend": backend, "architecture": architecture, "world_ms": w, "learner_ms": lr,
            "iteration_ms": statistics.median([a + b for a, b in zip(world_ms, learner_ms)])}
