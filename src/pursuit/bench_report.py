"""How ``pursuit bench`` prints its report (:func:`pursuit.bench.run_bench`): one line per row, then the GEMM
shapes of each part and of a training iteration with this machine's rates for them."""

from __future__ import annotations


def format_report(report: dict) -> str:
    """The report of :func:`run_bench` as the lines ``pursuit bench`` prints."""
    m = report["machine"]
    lines = [f"matmul float32: {m['matmul_square_gflops']:.1f} GFLOP/s square, "
             f"{m['matmul_encoder_shape_gflops']:.1f} GFLOP/s at the encoder's shape ({m['torch_threads']} threads)"]
    if "babbling_target_velocity_sd_deg" in report:
        sd = report["babbling_target_velocity_sd_deg"]
        lines.append(f"babbling target eye velocity SD: pan {sd['pan']:.3f}, tilt {sd['tilt']:.3f} deg/sample "
                     f"(paper {sd['paper_pan']}, {sd['paper_tilt']})")
    for section in ("world", "encoder", "training", "training_ops", "trials"):
        for name, row in report.get(section, {}).items():
            if "error" in row:
                lines.append(f"{section} {name}: unavailable ({row['error']})")
            elif section == "trials":
                lines += format_trials(name, row)
            elif section == "training_ops":
                lines += _format_training_ops(name, row)
            else:
                values = ", ".join(f"{k} {v:.2f}" for k, v in row.items() if isinstance(v, float))
                lines.append(f"{section} {name}: {values}")
                lines += _format_gemm_limits(row.get("gemm_limits", {}))  # encoder rows only
    return "\n".join(lines)


def _format_gemm_limits(limits: dict) -> list[str]:
    """Each part against the GEMMs it runs, then every GEMM shape once with this machine's rate for it."""
    lines = [f"  {part}: GEMMs {row['gemm_mflop']:.1f} MFLOP, limit {row['limit_ms']:.2f} ms at each shape's best "
             f"rate, ratio {row['ratio_to_limit']:.2f} (achieved {row['achieved_gflops']:.1f} GFLOP/s)"
             + (f"; {row['ops']:.0f} other operators ({row['op_mbytes']:.1f} MB) and {row['views']:.0f} views, floor "
                f"{row['floor_ms']:.2f} ms, ratio to limit + floor {row['ratio_to_limit_and_floor']:.2f}"
                if "floor_ms" in row else "")
             for part, row in limits.items()]
    shapes = {(*g["shape"], g["layout"]): g for row in limits.values() for g in row["gemms"]}
    lines += [f"    GEMM {'x'.join(map(str, shape[:4]))} {shape[4]} (batch x m x k x n, layout): {g['mflop']:.2f} "
              f"MFLOP, best {g['best_gflops']:.1f}, median {g['median_gflops']:.1f} GFLOP/s" for shape, g in shapes.items()]
    return lines


def _format_training_ops(backend: str, row: dict) -> list[str]:
    """What one training iteration dispatches: its GEMM limit, its non-GEMM floor, then each GEMM shape."""
    lines = [f"training {backend}, per iteration: GEMMs {row['gemm_mflop']:.1f} MFLOP, limit {row['gemm_limit_ms']:.2f} "
             f"ms at each shape's best rate; {row['ops']:.0f} other operators ({row['op_mbytes']:.1f} MB) and "
             f"{row['views']:.0f} views, floor {row['floor_ms']:.2f} ms (at {row['op_us']:.2f} us per operator, "
             f"{row['view_us']:.2f} per view, {row['cache_gbps']:.0f} GB/s in cache); the GEMMs took "
             f"{row['gemm_in_loop_ms']:.2f} ms in the loop, {row['gemm_evicted_limit_ms']:.2f} ms at their rates "
             "with the caches emptied first"]
    lines += [f"    GEMM {'x'.join(map(str, g['shape']))} {g['layout']} x{g['per_iteration']:.2f}: {g['mflop']:.2f} MFLOP, "
              f"best {g['best_gflops']:.1f}, caches emptied {g['evicted_gflops']:.1f}, in the loop "
              f"{g['in_loop_gflops']:.1f} GFLOP/s" for g in row["gemms"]]
    return lines


def format_trials(backend: str, result: dict) -> list[str]:
    lines = []
    for form, row in result.items():
        if not isinstance(row, dict):
            continue
        lines.append(f"trials {backend} ({form} stage 2), {result['trials']} trials on {result['cores']} cores: one "
                     f"trial alone {row['single_trial_iteration_ms']:.1f} ms/iteration")
        for mode, m in row["modes"].items():
            extra = f", world hidden {m['world_hidden']:.0%}" if "world_hidden" in m else ""
            limit = f", limit {m['limit_ms']:.1f} (ratio {m['ratio_to_limit']:.2f})" if "limit_ms" in m else ""
            lines.append(f"  {mode}: {m['trial_iteration_ms']:.1f} ms per trial-iteration (speed-up "
                         f"{m['speedup']:.2f}; learner {m['learner_ms']:.1f}, world {m['world_ms']:.1f} ms per "
                         f"iteration{extra}){limit}")
    return lines
