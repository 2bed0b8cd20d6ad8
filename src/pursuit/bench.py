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
    """Measured float32 matmul throughput (GFLOP/s) with torch's current thread count.

    Two shapes: square ``size``x``size``, and the encoder's typical [100x1024]·[1024x512] (stage 2, one scale).
    """
    out = {}
    for name, (m, k, p) in {"square": (size, size, size), "encoder_shape": (100, 1024, 512)}.items():
        a, b = torch.randn(m, k), torch.randn(k, p)
        ms = median_ms(lambda: a @ b, n)
        out[f"matmul_{name}_gflops"] = 2 * m * k * p / (ms * 1e-3) / 1e9
    out["torch_threads"] = torch.get_num_threads()
    return out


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


def run_bench(backends: list[str], n_steps: int) -> dict:
    """All benchmarks; a backend that cannot start is reported with its error instead of numbers."""
    report: dict = {"machine": matmul_gflops(), "world": {}}
    for backend in backends:
        try:
            report["world"][backend] = bench_world(backend, n_steps)
        except Exception as err:  # noqa: BLE001 - report, don't crash the whole benchmark
            report["world"][backend] = {"error": f"{type(err).__name__}: {err}"}
    return report
