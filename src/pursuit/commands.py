"""The ``pursuit`` commands: each ``cmd_*`` takes the parsed arguments (:func:`pursuit.cli.build_parser`) and
returns the exit code; each is a thin shell over the library (world -> ... -> reports).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

from pursuit.config import ConfigError

log = logging.getLogger("pursuit")


def _import_pybullet_quietly() -> None:
    """pybullet prints its build time to the process's stdout (fd 1) on import; send it to stderr instead so
    that ``--json`` output stays parseable."""
    import os

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        import pybullet  # noqa: F401
    except ImportError:
        pass
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def cmd_config(args) -> int:
    """Print every setting with its default, range and meaning, or the resolved config as TOML."""
    from pursuit.config import describe, to_dict
    from pursuit.learn.run_config import RunConfig, resolve_config

    if args.list:
        print("\n".join(describe(RunConfig)))
    else:
        import tomli_w

        print(tomli_w.dumps(to_dict(resolve_config(args.config, args.overrides))))
    return 0


def cmd_render(args) -> int:
    from pursuit.learn.run_config import resolve_config
    from pursuit.reports.views import render_views

    _import_pybullet_quietly()
    world_cfg = resolve_config(args.config, args.overrides).world  # preview any setting before a long run
    report = {}
    backends = ["pybullet", "mujoco"] if args.backend == "both" else [args.backend]
    for backend in backends:
        report[backend] = render_views(args.out, backend, n_babble=args.poses, seed=args.seed, cfg=world_cfg)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for backend, poses in report.items():
            for pose, row in poses.items():
                print(f"{row['backend']:>9} {pose:>8}: hand covers {row['fine_55']:.0%} of 55x55, "
                      f"{row['window_110']:.0%} of 110x110")
        print(f"images written to {args.out}")
    return 0


def cmd_bench(args) -> int:
    from pursuit.bench import run_bench
    from pursuit.bench_report import format_report

    _import_pybullet_quietly()
    import torch

    torch.set_num_threads(args.threads)
    backends = ["pybullet", "mujoco"] if args.backend == "all" else [args.backend]
    archs = tuple(a.replace("-", "_") for a in args.architectures.split(","))
    if args.trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {args.trials}")
    forms = tuple(args.forms.split(","))
    for form in forms:
        if form not in ("full", "span"):
            raise ConfigError(f"--forms takes full and/or span (learner.encoder.stage2_form), got {form!r}")
    report = run_bench(backends, args.steps, archs, tuple(args.parts.split(",")), trials=args.trials, forms=forms,
                       device=args.device, overrides=tuple(args.overrides))
    print(json.dumps(report, indent=2) if args.json else format_report(report))
    return 0


def _trial_folders(folder: Path) -> list[Path]:
    """The run folders of ``train --seeds`` inside ``folder`` (``seed<k>``, in seed order), or [] if none."""
    found = [d for d in folder.glob("seed*") if (d / "config.toml").exists() and d.name[4:].isdigit()]
    return sorted(found, key=lambda d: int(d.name[4:]))


def _branch_config(args) -> str:
    """The source run's ``config.toml``: the base of a branch's ``--set``."""
    if not args.branch_from:
        raise ConfigError("--branch-at needs --branch-from RUN")
    if args.config or args.architecture or args.seeds:
        raise ConfigError("--branch-from starts one run from RUN's own config.toml; change it with --set, not "
                          "--config, --architecture or --seeds")
    source_config = Path(args.branch_from) / "config.toml"
    if not source_config.is_file():
        raise ConfigError(f"cannot branch from {args.branch_from}: it holds no config.toml")
    return str(source_config)


def _train_targets(args) -> tuple[list[Path], list | None]:
    """The run folders and configs (None when resuming: each folder's own) that ``train`` was asked for; a branch
    takes its source's ``config.toml`` as the base of ``--set``."""
    from dataclasses import replace

    from pursuit.learn.run_config import resolve_config

    if args.resume:
        if (args.config or args.overrides or args.architecture or args.seed is not None or args.iterations or args.seeds
                or args.branch_from):
            raise ConfigError("--resume continues a run with its own config.toml; do not pass settings with it")
        folder = Path(args.resume)
        run_dirs = [folder] if (folder / "config.toml").exists() else _trial_folders(folder)
        if not run_dirs:
            raise ConfigError(f"cannot resume {folder}: it holds neither config.toml nor seed<k>/config.toml folders")
        return run_dirs, None
    if not args.out:
        raise ConfigError("give --out RUN (a new run folder) or --resume RUN")
    if args.seeds and args.seed is not None:
        raise ConfigError("give --seed or --seeds, not both")
    config_file = _branch_config(args) if args.branch_from or args.branch_at is not None else args.config
    overrides = list(args.overrides)
    if args.architecture:
        overrides.append("learner.encoder.architecture=" + args.architecture.replace("-", "_"))
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.iterations is not None:
        overrides.append(f"train.iterations={args.iterations}")
    cfg = resolve_config(config_file, overrides)
    if not args.seeds:
        return [Path(args.out)], [cfg]
    try:
        seeds = [int(x) for x in args.seeds.split(",")]
    except ValueError:
        raise ConfigError(f"--seeds takes comma-separated integers, e.g. 0,1,2; got {args.seeds!r}") from None
    return [Path(args.out) / f"seed{k}" for k in seeds], [replace(cfg, seed=k) for k in seeds]


def cmd_train(args) -> int:
    from pursuit.learn.stopping import TrainingStopped
    from pursuit.learn.train import DivergenceError, train_trials

    run_dirs, cfgs = _train_targets(args)
    again = f"pursuit train --resume {run_dirs[0].parent if len(run_dirs) > 1 else run_dirs[0]}"
    try:
        branch = None if not args.branch_from else [(Path(args.branch_from), args.branch_at)]
        train_trials(run_dirs, cfgs, resume=bool(args.resume), progress=not args.quiet, groups=args.groups,
                     world_processes=args.world_processes, branch_from=branch)
    except DivergenceError as err:
        print(f"pursuit: {err}", file=sys.stderr)
        return 3
    except TrainingStopped as stopped:
        print(f"pursuit: {stopped}\ncontinue with: {again}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"pursuit: stopped at once; continue from the last periodic checkpoint with: {again}", file=sys.stderr)
        return 130
    print("run finished: " + ", ".join(map(str, run_dirs)))
    return 0


def cmd_evaluate(args) -> int:
    from contextlib import nullcontext

    from pursuit.learn.run import list_eval_checkpoints
    from pursuit.learn.run_config import resolve_config
    from pursuit.learn.run_folder import hold_run_folder

    run = Path(args.run)
    checkpoints = list_eval_checkpoints(run)
    if not checkpoints:
        raise ConfigError(f"{run} holds no evaluation checkpoints (checkpoints/eval_*.pt); is it a training run?")
    chosen = sorted(checkpoints) if args.all else [args.checkpoint if args.checkpoint is not None else max(checkpoints)]
    missing = [c for c in chosen if c not in checkpoints]
    if missing:
        raise ConfigError(f"no checkpoint at iteration {missing[0]}; available: {sorted(checkpoints)}")
    cfg = resolve_config(str(run / "config.toml"), [])
    out_file = Path(args.out_file) if args.out_file else run / "evaluation.json"
    # only an out-file inside the run folder writes there; one elsewhere lets evaluations of a run go side by side
    hint = ", or give --out-file outside the run folder"
    with hold_run_folder(run, "evaluate", hint) if out_file.resolve().parent == run.resolve() else nullcontext():
        return _evaluate(args, run, cfg, checkpoints, chosen, out_file)


def _evaluate(args, run: Path, cfg, checkpoints: dict, chosen: list[int], out_file: Path) -> int:
    import torch

    from pursuit.config import apply_overrides
    from pursuit.learn.evaluate import CONDITIONS, EvalConfig, check_evaluation_checkpoint, evaluate_checkpoint
    from pursuit.world.scene import World

    torch.set_num_threads(cfg.train.threads)  # as training does: parallel evaluations must not oversubscribe
    ecfg = EvalConfig(n_trajectories=args.trajectories, length_it=args.length, test_seed=args.test_seed,
                      sampling_draw=args.sampling_draw, online_actor=args.online_actor,
                      shared_actor_in_the_dark=args.shared_actor_in_the_dark, vision_reference=args.vision_reference)
    modes = ("sampled", "greedy") if args.modes == "both" else tuple(args.modes.split(","))
    if not set(modes) <= {"sampled", "greedy"}:
        raise ConfigError(f"--modes takes sampled, greedy, sampled,greedy or both, got {args.modes!r}")
    conditions = tuple(args.conditions.split(","))
    if not set(conditions) <= set(CONDITIONS):
        raise ConfigError(f"--conditions takes {', '.join(CONDITIONS)}, got {args.conditions!r}")
    for it in set(chosen) | ({0} & set(checkpoints) if not args.no_untrained else set()):
        check_evaluation_checkpoint(checkpoints[it], cfg)  # before the world's set-up: a wrong file fails at once
    bad = [o for o in args.world_overrides if not o.strip().startswith("world.")]
    if bad:
        raise ConfigError(f"--world-set changes the test world only: keys start with 'world.', got {bad[0]!r}")
    world = World(apply_overrides(cfg, args.world_overrides).world, seed=cfg.seed)
    results = {}
    try:
        for it in chosen:
            if 0 in checkpoints and 0 not in results and not args.no_untrained:
                results[0] = evaluate_checkpoint(checkpoints[0], world, ecfg, modes=modes, progress=_eval_progress(0),
                                                 conditions=conditions)
            if it not in results:  # the references (oracle, supervised actor) once, at the last checkpoint chosen
                results[it] = evaluate_checkpoint(checkpoints[it], world, ecfg, modes=modes,
                                                  references=args.references and it == chosen[-1],
                                                  progress=_eval_progress(it), conditions=conditions)
    finally:
        world.close()
    out = {"run": str(run), "protocol": {"trajectories": ecfg.n_trajectories, "length_it": ecfg.length_it,
                                           "test_seed": ecfg.test_seed, "sampling_draw": ecfg.sampling_draw,
                                           "online_actor": ecfg.online_actor,
                                           "shared_actor_in_the_dark": ecfg.shared_actor_in_the_dark,
                                           "vision_reference": ecfg.vision_reference,
                                           "world_overrides": args.world_overrides},
           "checkpoints": results}
    out_file.write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=2) if args.json else _format_eval(out))
    return 0


def _eval_progress(iteration: int):
    """A progress callback for evaluate: one line per finished condition on stderr, as it finishes."""
    def report(name: str, summary: dict) -> None:
        print(f"checkpoint {iteration}: {name} RMSE {summary['mean']:.3f} ± {summary['sem']:.3f}", file=sys.stderr,
              flush=True)
    return report


def _format_eval(out: dict) -> str:
    lines = [f"tracking RMSE (deg/sample), {out['protocol']['trajectories']} trajectories x "
             f"{out['protocol']['length_it']} iterations; mean ± s.e.m."]
    for it, res in sorted(out["checkpoints"].items()):
        lines.append(f"iteration {it}:")
        for key, row in res.items():
            if isinstance(row, dict) and "mean" in row:
                gain = "".join(f"  gain {axis} {row[f'gain_{axis}']:.2f}" for axis in ("pan", "tilt")
                               if f"gain_{axis}" in row)
                gain += "".join(f"  feedback / feedforward {axis} {row[f'gain_feedback_{axis}']:.2f} / "
                                f"{row[f'gain_feedforward_{axis}']:.2f}" for axis in ("pan", "tilt")
                                if f"gain_feedback_{axis}" in row)
                if row.get("logit_sd_visual"):
                    gain += f"  logit SD P/V {row['logit_sd_proprio'] / row['logit_sd_visual']:.2f}"
                if "entropy" in row:
                    gain += f"  entropy {row['entropy']:.2f}"
                if "dark_teacher_kl" in row:
                    gain += f"  teacher's KL from the dark policy {row['dark_teacher_kl']:.2f}"
                lines.append(f"  {key:<24} {row['mean']:.3f} ± {row['sem']:.3f}{gain}")
        if res.get("proprio_actor") == "dark_policy":
            lines.append("  proprio/* acted with the policy for the dark (learner.controller.dark_policy_step)")
    return "\n".join(lines)


def _threads_of_run(run: str | Path) -> None:
    """Run torch with the run's own ``train.threads``, as its training did, so that analyses run side by side
    never oversubscribe the cores."""
    import torch

    from pursuit.learn.run_config import resolve_config

    torch.set_num_threads(resolve_config(str(Path(run) / "config.toml"), []).train.threads)


def cmd_stage2(args) -> int:
    from pathlib import Path

    from pursuit.experiments.stage2_health import analyse_checkpoint
    from pursuit.learn.run import list_eval_checkpoints

    checkpoints = list_eval_checkpoints(args.run)
    if not checkpoints:
        raise ConfigError(f"{args.run} holds no evaluation checkpoints (checkpoints/eval_*.pt)")
    _threads_of_run(args.run)
    it = args.checkpoint if args.checkpoint is not None else max(checkpoints)
    if it not in checkpoints:
        raise ConfigError(f"no checkpoint at iteration {it}; available: {sorted(checkpoints)}")
    out = args.out or str(Path(args.run) / "stage2")
    result = analyse_checkpoint(str(checkpoints[it]), out, n_it=args.iterations, act=args.policy)
    print(json.dumps(result, indent=1, default=str) if args.json else
          f"stage-2 analysis of iteration {it} written to {out}")
    return 0


def cmd_diagnose(args) -> int:
    from pursuit.experiments.controller_diagnostics import diagnose, format_report

    if (Path(args.run) / "config.toml").exists():  # else diagnose names what is missing
        _threads_of_run(args.run)
    out = diagnose(args.run, features=not args.no_features, iteration=args.checkpoint)
    print(json.dumps(out, indent=1) if args.json else format_report(out))
    return 0


def cmd_pretrain(args) -> int:
    from pursuit.encoder.stage1 import load_bases, pretrain_main

    meta = pretrain_main(args.out, seed=args.seed, n_updates=args.updates)
    if args.plot:
        from pursuit.reports.bases import plot_bases

        plot_bases(load_bases(args.out)[0], Path(args.out).with_suffix(".png"))
    print(json.dumps(meta["report"], indent=2) if args.json else f"stage-1 bases written to {args.out}: "
          + ", ".join(f"{scale}: " + ", ".join(f"{k} {v:.3g}" for k, v in rep.items() if isinstance(v, float))
                      for scale, rep in meta["report"].items()))
    return 0


def cmd_reproduce(args) -> int:
    import shlex

    from pursuit.experiments.backends import StudyStopped
    from pursuit.experiments.study import study_config
    from pursuit.reproduce import reproduce

    _import_pybullet_quietly()
    study = study_config(args.scale, args.overrides)
    try:
        result = reproduce(args.out, study, backend=args.backend, workers=args.workers, address=args.address,
                           train_only=args.train_only)
    except StudyStopped as stopped:
        again = " ".join(["pursuit reproduce --out", args.out, "--scale", args.scale]
                         + [f"--set {shlex.quote(o)}" for o in args.overrides])
        print(f"pursuit: study {stopped}\ncontinue with: {again}", file=sys.stderr)
        return 130
    print(f"study trained in {result}" if args.train_only else f"report written: {result}")
    return 0


def cmd_analyse(args) -> int:
    from pathlib import Path

    from pursuit.experiments.analyses import analyse_run
    from pursuit.experiments.study import study_config
    from pursuit.learn.run import list_eval_checkpoints

    _import_pybullet_quietly()
    import torch

    study = study_config(args.scale, args.overrides)
    torch.set_num_threads(study.threads)
    for run in map(Path, args.runs):
        if not list_eval_checkpoints(run):
            raise ConfigError(f"{run} holds no evaluation checkpoints (checkpoints/eval_*.pt); is it a training run?")
        analyse_run(run, study, on_stage=lambda name, run=run: log.info("%s: %s", run.name, name))
        print(f"analysed {run} (artifacts in {run / 'analysis'})")
    return 0


def cmd_figure(args) -> int:
    from pathlib import Path

    from pursuit.reports.artifacts import MissingArtifact, load_runs
    from pursuit.reports.figures import FIGURES

    names = list(FIGURES) if args.name == "all" else [args.name]
    if names[0] not in FIGURES:
        raise ConfigError(f"unknown figure {args.name!r}; choose from all, {', '.join(FIGURES)}")
    try:
        runs = load_runs(args.runs)
    except MissingArtifact as err:
        print(f"pursuit: {err}", file=sys.stderr)
        return 1
    for name in names:
        try:
            fig = FIGURES[name](runs, Path(args.out))
        except MissingArtifact as err:
            print(f"pursuit: figure {name} not drawn: {err}", file=sys.stderr)
            if len(names) == 1:
                return 1
            continue
        print("\n".join(str(p) for p in fig.paths))
    return 0
