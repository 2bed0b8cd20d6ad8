"""Benchmarks (``pursuit bench``): ms per iteration per component, beside this machine's own measured float32
matmul throughput, so that figures can be read as ratios to what the hardware allows."""

from __future__ import annotations

import statistics
import time
from dataclasses import replace
from functools import partial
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
    from pursuit.encoder.cost import matmul_gflops as encoder_shape_gflops

    a, b = torch.randn(size, size), torch.randn(size, size)
    square = 2 * size**3 / (median_ms(lambda: a @ b, n) * 1e-3) / 1e9
    return {"matmul_square_gflops": square, "matmul_encoder_shape_gflops": encoder_shape_gflops(n_iter=n),
            "torch_threads": torch.get_num_threads()}


def bench_world(backend: str, n_steps: int = 100, seed: int = 0, n_textures: int = 5) -> dict[str, float]:
    """ms per env step (render + kinematics + senses), per 110x110 render, and per texture change (a new plane
    texture at a new distance: loaded, low-passed for the distance and put on the plane; training makes one every
    ``world.schedule.reset_it`` iterations) for one backend."""
    from pursuit.world.render.base import RenderConfig
    from pursuit.world.scene import World, WorldConfig

    cfg = WorldConfig(render=RenderConfig(backend=backend))
    world = World(cfg, seed=seed)
    rng = np.random.default_rng(seed)
    try:
        step_ms = median_ms(lambda: world.step(rng.integers(0, 11, size=2)), n_steps)
        render_ms = median_ms(world.renderer.render_window, n_steps)
        texture_ms = median_ms(world.new_texture, n_textures, warmup=1)
        name = type(world.renderer).__name__
    finally:
        world.close()
    return {"backend": name, "env_step_ms": step_ms, "render_window_ms": render_ms, "texture_change_ms": texture_ms,
            "texture_change_ms_per_it": texture_ms / cfg.schedule.reset_it}


def run_bench(backends: list[str], n_steps: int, architectures: tuple[str, ...] = ("predictive",),
              parts: tuple[str, ...] = ("world", "encoder", "training"), trials: int = 1,
              forms: tuple[str, ...] = ("full",), device: str = "cpu", overrides: tuple[str, ...] = ()) -> dict:
    """All benchmarks; a backend that cannot start is reported with its error instead of numbers. ``overrides``
    (``KEY=VALUE``, as ``pursuit train --set``) change the timed learner, e.g. ``learner.encoder.stage2.pca_dim=256``.

    ``world``: ms per env step and per render for each backend; ``encoder``: ms per component per architecture
    (paper sizes, learning) and the ratio to the matmul limit; ``training``: ms per training iteration, all
    included, per backend; with ``trials`` > 1 also :func:`bench_trials` per backend and stage-2 form.
    """
    report: dict = {"machine": matmul_gflops()}
    if "world" in parts:
        from pursuit.world.scene import WorldConfig, babbling_target_velocity_sd

        report["world"] = {b: _guard(bench_world, b, n_steps) for b in backends}
        sd = babbling_target_velocity_sd(WorldConfig())
        report["babbling_target_velocity_sd_deg"] = {"pan": float(sd[0]), "tilt": float(sd[1]),
                                                     "paper_pan": 0.7337, "paper_tilt": 0.6387}
    if "encoder" in parts:
        from pursuit.encoder.cost import bench_encoder
        from pursuit.learn.loop import resolve_device

        dev = resolve_device(device)
        enc = _encoder_config(overrides)
        report["encoder"] = {a: {**bench_encoder(replace(enc, architecture=a), n_iter=max(10, n_steps // 4),
                                                 device=dev), "device": str(dev)} for a in architectures}
    if "training" in parts:
        threads = torch.get_num_threads()

        def training_row(backend: str, n: int, piped: bool) -> dict:
            return {"backend": backend, "architecture": "predictive",
                    **bench_loop(backend, [0], n, threads=threads, world_processes=piped, overrides=overrides)}

        # the plain loop, then the world in its own process, rendering while the learner learns
        report["training"] = {name: _guard(partial(training_row, piped=piped), b, max(20, n_steps // 2))
                              for b in backends for name, piped in ((b, False), (f"{b}, world process", True))}
        report["training_ops"] = {b: _guard(lambda b_, _: training_ops(b_, overrides), b, 0) for b in backends}
        _add_limits(report, overrides)
    if trials > 1:
        report["trials"] = {b: _guard(lambda b_, n_: bench_trials(b_, trials, n_, forms, device, overrides), b,
                                      max(20, n_steps // 2)) for b in backends}
        _add_trial_limits(report, overrides)
    if overrides:
        report["overrides"] = list(overrides)
    return report


def _encoder_config(overrides: tuple[str, ...] = ()):
    """The encoder settings of a run with ``overrides`` (the defaults without)."""
    from pursuit.config import apply_overrides
    from pursuit.learn.run_config import RunConfig

    return apply_overrides(RunConfig(), list(overrides)).learner.encoder


def _add_trial_limits(report: dict, overrides: tuple[str, ...] = ()) -> None:
    """Per trial-iteration limit of each mode: one trial's GEMMs at each shape's rate (:func:`training_ops`, the full
    stage-2 form when the training part ran), else its encoder arithmetic (of its stage-2 form) at the 1-thread
    matmul rate, plus its render, divided by the trials that can run at once (cores)."""
    from pursuit.encoder.cost import encoder_flops
    from pursuit.encoder.cost import matmul_gflops as encoder_shape_gflops

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    one_thread = encoder_shape_gflops()
    torch.set_num_threads(threads)
    report["machine"]["matmul_encoder_shape_gflops_1_thread"] = one_thread
    for backend, result in report["trials"].items():
        render = report.get("world", {}).get(backend, {}).get("render_window_ms")
        if "error" in result or render is None:
            continue
        at_once = min(result["trials"], result["cores"])
        for form, row in result.items():
            if not isinstance(row, dict):
                continue
            arithmetic_ms = encoder_flops(replace(_encoder_config(overrides), stage2_form=form)) / 1e9 / one_thread * 1e3
            row["arithmetic_ms_1_thread"] = arithmetic_ms
            ops = report.get("training_ops", {}).get(backend, {})  # the full form, at the bench's threads
            if form == "full" and "gemm_limit_ms" in ops and report["machine"]["torch_threads"] == 1:
                row["limit_single_rate_ms"] = (arithmetic_ms + render) / at_once
                arithmetic_ms = ops["gemm_limit_ms"]
            for mode in row["modes"].values():
                mode["limit_ms"] = (arithmetic_ms + render) / at_once
                mode["ratio_to_limit"] = mode["trial_iteration_ms"] / mode["limit_ms"]


def training_ops(backend: str, overrides: tuple[str, ...] = (), first: int = 20, last: int = 29) -> dict:
    """What one real training iteration dispatches (the loop of :func:`bench_loop`, one trial, recorded from after
    iteration ``first`` to after ``last``, so that no window's end and its diagnostics fall inside): per iteration,
    every GEMM shape with its count and this machine's best rate for it, ``gemm_limit_ms`` (their sum at those
    rates), ``gemm_in_loop_ms`` and each shape's ``in_loop_gflops`` (the same GEMMs timed where they ran, in the
    loop: what the caches the loop leaves cost them), the other operators (``ops``, ``views``) and the bytes they
    pass, and ``floor_ms``: those operators at this machine's least cost per operator plus their bytes at its
    in-cache bandwidth (:func:`op_floor_rates`), the time no eager implementation with these operators can beat
    (docs/speed.md, "The training iteration's limit"); and ``gemm_evicted_limit_ms`` with each shape's
    ``evicted_gflops``: the same GEMMs at their rate with the caches emptied first (:func:`gemm_evicted_rate`), the
    operands coming from memory as the loop's do (docs/speed.md, "Stop 41")."""
    from collections import Counter

    from pursuit.encoder.cost import OpRecorder, gemm_evicted_rate, gemm_rate, op_floor_rates

    recorder, n, active = OpRecorder(), last - first, []

    def record(report) -> None:
        if report.iteration == first:
            active.append(recorder.__enter__())
        elif report.iteration == last:
            recorder.__exit__(None, None, None)
            active.clear()

    try:
        bench_loop(backend, [0], 30, overrides=overrides, callback=record)
    finally:  # a loop that fails while recording must not leave the dispatch mode on
        if active:
            recorder.__exit__(None, None, None)
    floor = op_floor_rates()
    counts = Counter(recorder.gemms)
    gemms = [{"shape": [g.batch, g.m, g.k, g.n], "layout": g.layout, "per_iteration": c / n, "mflop": g.flops / 1e6,
              "best_gflops": gemm_rate(g)["best"], "evicted_gflops": gemm_evicted_rate(g)["best"],
              "in_loop_gflops": g.flops * c / recorder.gemm_s[g] / 1e9}
             for g, c in counts.most_common()]
    return {"gemms": gemms, "gemm_mflop": sum(g["mflop"] * g["per_iteration"] for g in gemms),
            "gemm_limit_ms": sum(g["mflop"] * g["per_iteration"] / g["best_gflops"] for g in gemms),
            "gemm_evicted_limit_ms": sum(g["mflop"] * g["per_iteration"] / g["evicted_gflops"] for g in gemms),
            "gemm_in_loop_ms": sum(recorder.gemm_s.values()) / n * 1e3,
            "ops": recorder.n_ops / n, "views": recorder.n_views / n, "op_mbytes": recorder.bytes / n / 1e6, **floor,
            "floor_ms": (recorder.n_ops * floor["op_us"] + recorder.n_views * floor["view_us"]) / n / 1e3
            + recorder.bytes / n / floor["cache_gbps"] / 1e6}


def _add_limits(report: dict, overrides: tuple[str, ...] = ()) -> None:
    """The ratio of each training iteration to its limit: the GEMMs it dispatches, each at this machine's rate for
    its shape (:func:`training_ops`), plus the backend's render time; and beside it, ``limit_single_rate_ms``, the
    predictive encoder's counted arithmetic at the one encoder-shape rate plus the render (the limit before
    2026-12-24), the ratio to the limit plus the non-GEMM floor, and ``ratio_to_evicted_limit_and_floor``: with the
    GEMMs at their rate from memory instead (:func:`training_ops`)."""
    from pursuit.encoder.cost import encoder_flops

    gflops = report["machine"]["matmul_encoder_shape_gflops"]
    arithmetic_ms = encoder_flops(_encoder_config(overrides)) / 1e9 / gflops * 1e3
    for row in report["training"].values():
        render = report.get("world", {}).get(row.get("backend"), {}).get("render_window_ms")
        if "iteration_ms" in row and render is not None:
            # a world in its own process renders on another core while the learner learns: off the critical path
            render = 0.0 if row["world_processes"] else render
            ops = report.get("training_ops", {}).get(row["backend"], {})
            row["limit_single_rate_ms"] = arithmetic_ms + render
            row["limit_ms"] = ops["gemm_limit_ms"] + render if "gemm_limit_ms" in ops else row["limit_single_rate_ms"]
            row["ratio_to_limit"] = row["iteration_ms"] / row["limit_ms"]
            if "floor_ms" in ops:
                row["ratio_to_limit_and_floor"] = row["iteration_ms"] / (row["limit_ms"] + ops["floor_ms"])
            if "gemm_evicted_limit_ms" in ops:
                row["evicted_limit_ms"] = ops["gemm_evicted_limit_ms"] + render
                row["ratio_to_evicted_limit_and_floor"] = row["iteration_ms"] / (row["evicted_limit_ms"] + ops["floor_ms"])


def _trial_worker(backend: str, n_steps: int, seed: int, form: str, device: str, overrides: tuple[str, ...],
                  start_event, queue) -> None:
    """One trial of the "processes" mode of :func:`bench_trials` (a worker process, one torch thread)."""
    start_event.wait()
    queue.put(bench_loop(backend, [seed], n_steps, stage2_form=form, device=device, overrides=overrides))


def bench_loop(backend: str, seeds: list[int], n_steps: int, threads: int = 1, groups: int = 1,
               world_processes: bool = False, stage2_form: str = "full", device: str = "cpu",
               overrides: tuple[str, ...] = (), callback: Callable | None = None) -> dict:
    """Time the real training loop (:func:`pursuit.learn.train.train_trials`) for ``len(seeds)`` trials in this
    process, in a temporary folder, past the stage-2 warm-up and burn-in (stage-2 learning and the NAC included).
    ``overrides`` (``KEY=VALUE``) change the run's settings, last (the tests time a tiny learner this way);
    ``callback`` is the loop's (:func:`pursuit.learn.train.train_trials`).

    Returns medians over 10-iteration windows (the first two skipped): ``iteration_ms`` (wall time of one
    iteration of all trials), ``trial_iteration_ms`` (÷ trials), and this process's ``learner_ms`` and
    ``world_ms`` per iteration (stepping the worlds, or waiting for the world processes).
    """
    import json
    import logging
    import tempfile
    from pathlib import Path

    from pursuit.config import apply_overrides
    from pursuit.learn.run_config import RunConfig
    from pursuit.learn.train import train_trials

    window, skip = 10, 2
    iterations = window * (skip + max(1, -(-n_steps // window)))
    base = apply_overrides(RunConfig(), [
        f'world.render.backend="{backend}"', f'learner.encoder.stage2_form="{stage2_form}"',
        "learner.encoder.stage2.warmup_it=0", "learner.encoder.stage2.burnin_it=5", "train.controller_start_it=0",
        f'train.device="{device}"',
        f"train.iterations={iterations}", f"train.log_every_it={window}", f"train.threads={threads}",
        f"train.resume_every_it={window * (iterations // window + 1)}", f"train.eval_every_it={iterations + 1}",
        *overrides])
    with tempfile.TemporaryDirectory(prefix="pursuit-bench-") as tmp:
        dirs = [Path(tmp) / f"seed{s}" for s in seeds]
        cfgs = [replace(base, seed=s) for s in seeds]
        run_log = logging.getLogger("pursuit.learn.train")
        level, torch_threads = run_log.level, torch.get_num_threads()
        run_log.setLevel(logging.WARNING)  # the loop's per-window progress lines are noise here
        try:
            train_trials(dirs, cfgs, progress=False, groups=groups, world_processes=world_processes,
                         callback=callback)
        finally:  # the loop sets train.threads; leave the caller's setting as it was
            run_log.setLevel(level)
            torch.set_num_threads(torch_threads)
        rows = [json.loads(x) for x in (dirs[0] / "metrics.jsonl").read_text().splitlines()][skip:]
    it_ms = statistics.median(1e3 / r["it_per_s"] for r in rows)
    return {"trials": len(seeds), "threads": threads, "groups": groups, "world_processes": world_processes,
            "stage2_form": stage2_form, "device": device, "iteration_ms": it_ms, "trial_iteration_ms": it_ms / len(seeds),
            "learner_ms": statistics.median(r["learner_ms"] for r in rows),
            "world_ms": statistics.median(r["world_ms"] for r in rows)}


def _collect(queue, procs) -> list[dict]:
    """One result per process; a process that dies without one is an error, not a hang."""
    import queue as queue_mod

    rows: list[dict] = []
    while len(rows) < len(procs):
        try:
            rows.append(queue.get(timeout=5))
        except queue_mod.Empty:
            dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
            if dead:
                raise RuntimeError(f"a benchmark trial process failed (exit codes {dead}); its error is above") from None
    for p in procs:
        p.join()
    return rows


def bench_trials(backend: str, n_trials: int, n_steps: int = 100, forms: tuple[str, ...] = ("full",),
                 device: str = "cpu", overrides: tuple[str, ...] = ()) -> dict:
    """ms per trial-iteration with ``n_trials`` independent trials at once, in three ways, beside one trial alone
    (one process, one torch thread), all through the real training loop (:func:`bench_loop`, with ``overrides``):

    * ``processes``: one process per trial, one torch thread each (how ``pursuit reproduce`` runs a study);
    * ``batched``: all trials in one process, learners batched, worlds in the process, torch threads = cores;
    * ``batched_world_processes``: all trials in one process, every world in its own worker process, the trials
      in two learner groups that take turns, so one group's worlds render while the other group computes.
      ``world_hidden`` is the share of the worlds' work (trials × the single trial's world time) that this
      process did not wait for.
    """
    import os

    from pursuit.processes import forkserver_context

    cores = os.cpu_count() or 1
    ctx = forkserver_context(__name__, "pursuit.learn.train")  # what each trial's process runs
    out: dict = {"trials": n_trials, "cores": cores, "device": device}
    for form in forms:
        kw = dict(stage2_form=form, device=device, overrides=overrides)
        single = bench_loop(backend, [0], n_steps, **kw)
        start, queue = ctx.Event(), ctx.Queue()
        procs = [ctx.Process(target=_trial_worker, args=(backend, n_steps, seed, form, device, overrides, start, queue))
                 for seed in range(n_trials)]
        for p in procs:
            p.start()
        start.set()
        rows = _collect(queue, procs)
        per_process = statistics.median(r["iteration_ms"] for r in rows)
        modes = {"processes": {"trials": n_trials, "threads": 1, "iteration_ms": per_process,
                               "trial_iteration_ms": per_process / n_trials,
                               "learner_ms": statistics.median(r["learner_ms"] for r in rows),
                               "world_ms": statistics.median(r["world_ms"] for r in rows)},
                 "batched": bench_loop(backend, list(range(n_trials)), n_steps, threads=min(n_trials, cores), **kw),
                 "batched_world_processes": bench_loop(backend, list(range(n_trials)), n_steps, threads=1,
                                                       groups=min(2, n_trials), world_processes=True, **kw)}
        wp = modes["batched_world_processes"]
        wp["world_hidden"] = 1.0 - wp["world_ms"] / (n_trials * single["world_ms"])
        for row in modes.values():
            row["speedup"] = single["trial_iteration_ms"] / row["trial_iteration_ms"]
        out[form] = {"single_trial_iteration_ms": single["trial_iteration_ms"], "single_learner_ms": single["learner_ms"],
                     "single_world_ms": single["world_ms"], "modes": modes}
    return out


def _guard(fn, backend: str, n: int) -> dict:
    try:
        return fn(backend, n)
    except Exception as err:  # noqa: BLE001 - report, don't crash the whole benchmark
        return {"error": f"{type(err).__name__}: {err}"}
