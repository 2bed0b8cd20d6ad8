"""The ``pursuit`` command line: the parser, the examples, and how errors reach the user; the commands themselves
are :mod:`pursuit.commands`."""

from __future__ import annotations

import argparse
import logging
import sys

from pursuit.commands import (
    cmd_analyse,
    cmd_bench,
    cmd_config,
    cmd_diagnose,
    cmd_evaluate,
    cmd_figure,
    cmd_pretrain,
    cmd_render,
    cmd_reproduce,
    cmd_stage2,
    cmd_train,
)
from pursuit.config import ConfigError

log = logging.getLogger("pursuit")


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML (or YAML) config file")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one setting, e.g. --set world.plane.distance_m=0.5 (repeatable)")


EXAMPLES = {
    "config": "pursuit config --list | grep controller",
    "render": "pursuit render --out views --backend mujoco --set world.render.hand_texture=dead_leaves",
    "bench": "pursuit bench --threads 1",
    "pretrain": "pursuit pretrain --out bases --plot",
    "stage2": "pursuit stage2 runs/r1",
    "train": "pursuit train --out runs/r1 --set train.iterations=20000",
    "reproduce": "pursuit reproduce --out study --scale smoke",
    "analyse": "pursuit analyse runs/r1 --scale medium",
    "figure": "pursuit figure all study/runs/*",
    "diagnose": "pursuit diagnose runs/r1",
    "evaluate": "pursuit evaluate runs/r1 --trajectories 3",
}


def _command(sub, name: str, help: str) -> argparse.ArgumentParser:  # noqa: A002 - argparse's own name
    """A subcommand whose --help ends with an example."""
    return sub.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".",
                          epilog=f"example: {EXAMPLES[name]}", formatter_class=argparse.RawDescriptionHelpFormatter)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pursuit", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Learned, marker-free eye-hand tracking by predictive multisensory integration (Wijesinghe, "
                    "Triesch & Shi 2018): train, evaluate and reproduce the paper's results.",
        epilog="examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES.values())
               + "\n\n'pursuit COMMAND --help' describes one command.")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--debug", action="store_true", help="show the Python traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True)

    _add_tool_commands(sub)
    _add_training_commands(sub)
    _add_analysis_commands(sub)
    return parser


def _add_tool_commands(sub) -> None:
    """config, render, bench, pretrain, stage2: settings, the scene, timings, stage-1 bases, a stage-2 check."""
    p = _command(sub, "config", help="show the settings")
    _add_config_args(p)
    p.add_argument("--list", action="store_true", help="every key with default, range and meaning")
    p.set_defaults(func=cmd_config)

    p = _command(sub, "render", help="write images of the scene and report hand coverage")
    p.add_argument("--out", required=True, help="output folder for the PNGs")
    p.add_argument("--backend", choices=["auto", "pybullet", "mujoco", "both"], default="both")
    p.add_argument("--poses", type=int, default=3, help="babbling poses besides home")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print hand coverage per pose and backend as JSON")
    _add_config_args(p)
    p.set_defaults(func=cmd_render)

    p = _command(sub, "bench", help="timings per component and this machine's matmul throughput")
    p.add_argument("--backend", choices=["auto", "pybullet", "mujoco", "all"], default="all")
    p.add_argument("--steps", type=int, default=200, help="timed steps per measurement (median reported)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (time on an otherwise idle machine)")
    p.add_argument("--parts", default="world,encoder,training", help="comma-separated: world, encoder, training")
    p.add_argument("--architectures", default="predictive,no-prediction,sparse-coding",
                   help="encoder architectures to time")
    p.add_argument("--trials", type=int, default=1,
                   help="also time this many independent trials at once (processes, batched, batched with world "
                        "processes), beside one alone")
    p.add_argument("--forms", default="full", help="stage-2 forms for --trials: full, span or full,span")
    p.add_argument("--device", choices=["cpu", "cuda", "auto"], default="cpu",
                   help="where the learner computes in the encoder and --trials timings (train.device)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="time a learner with this setting changed, e.g. --set learner.encoder.stage2.pca_dim=256 (repeatable)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_bench)

    p = _command(sub, "pretrain", help="pre-train the stage-1 GASSOM bases on natural images")
    p.add_argument("--out", required=True, help="output file (.pt); with --plot also .png/.pdf of the bases")
    p.add_argument("--plot", action="store_true", help="draw the bases as the paper's 16x16 arrays (Fig. 4A,B)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--updates", type=int, default=20_000, help="online updates per scale")
    p.add_argument("--json", action="store_true", help="print the diversity report as JSON")
    p.set_defaults(func=cmd_pretrain)

    p = _command(sub, "stage2", help="stage-2 health and drifting-grating tuning (Fig. 5) of a checkpoint")
    p.add_argument("run", help="run folder")
    p.add_argument("--checkpoint", type=int, metavar="ITER", help="iteration (default: the last)")
    p.add_argument("--out", help="output folder (default RUN/stage2)")
    p.add_argument("--iterations", type=int, default=1000, help="babbling iterations for the live-node count")
    p.add_argument("--policy", action="store_true", help="let the policy move the eye (default: eye still)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_stage2)


def _add_training_commands(sub) -> None:
    """train (one run, or several seeds together) and reproduce (the whole study)."""
    p = _command(sub, "train", help="train the model (or --resume a killed run)")
    p.add_argument("--out", help="new run folder")
    p.add_argument("--resume", metavar="RUN", help="continue this run exactly from its last checkpoint")
    p.add_argument("--branch-from", metavar="RUN", help="start a new run (--out) from RUN's evaluation checkpoint "
                   "with RUN's settings changed by --set, e.g. a late change of step size (docs/runs.md)")
    p.add_argument("--branch-at", type=int, metavar="IT", help="with --branch-from: the checkpoint's iteration "
                   "(default: RUN's last)")
    _add_config_args(p)
    p.add_argument("--architecture", choices=["predictive", "no-prediction", "sparse-coding"])
    p.add_argument("--seed", type=int)
    p.add_argument("--seeds", help="train these independent trials together in one process (e.g. 0,1,2), one run "
                   "folder OUT/seed<k> each, each exactly as if trained alone; --resume OUT continues them")
    p.add_argument("--groups", type=int, default=1, help="with --seeds: learner batches that take turns")
    p.add_argument("--world-processes", action="store_true",
                   help="run each world in its own process, rendering while the learner learns (one run too; needs a "
                   "free core per world)")
    p.add_argument("--iterations", type=int)
    p.add_argument("--quiet", action="store_true", help="log lines instead of a progress bar")
    p.set_defaults(func=cmd_train)

    p = _command(sub, "reproduce", help="the whole study: train the grid, analyse, draw every figure, report")
    p.add_argument("--out", required=True, help="study folder (runs are cached there; a rerun resumes)")
    p.add_argument("--scale", choices=["smoke", "medium", "paper"], default="paper",
                   help="smoke: every code path in minutes; medium: about 3 h on 2 cores; paper: the paper's protocol, about a day on 2 cores")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--workers", type=int, default=2, help="runs at a time (one CPU each)")
    p.add_argument("--address", help="Ray cluster address (default: start a local Ray instance)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a study setting, e.g. --set trials=2 or --set final.length_it=500")
    p.add_argument("--train-only", action="store_true", help="train the grid; analyse and report later")
    p.set_defaults(func=cmd_reproduce)


def _add_analysis_commands(sub) -> None:
    """analyse, figure, diagnose, evaluate: what trained runs show."""
    p = _command(sub, "analyse", help="run every analysis of the study on existing training runs")
    p.add_argument("runs", nargs="+", help="run folders (pursuit train --out RUN)")
    p.add_argument("--scale", choices=["smoke", "medium", "paper"], default="paper", help="the analyses' protocols")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a study setting, e.g. --set final.n_trajectories=5")
    p.set_defaults(func=cmd_analyse)

    p = _command(sub, "figure", help="draw one figure (or all) from saved run artifacts")
    p.add_argument("name", help="all, bases, prediction, tuning, curves, frequency, heatmaps, ablation, appearance")
    p.add_argument("runs", nargs="+", help="run folders (study DIR/runs/*) with analysis/ artifacts")
    p.add_argument("--out", default="figures", help="output folder")
    p.set_defaults(func=cmd_figure)

    p = _command(sub, "diagnose", help="controller diagnostics of a run: gain, entropy, pathway logits, slip read-out")
    p.add_argument("run", help="run folder")
    p.add_argument("--checkpoint", type=int, metavar="ITER", help="checkpoint for the feature measurements (default: last)")
    p.add_argument("--no-features", action="store_true", help="only the logged windows (no world, seconds)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_diagnose)

    p = _command(sub, "evaluate", help="tracking RMSE of a run's checkpoints (no learning)")
    p.add_argument("run", help="run folder")
    p.add_argument("--checkpoint", type=int, metavar="ITER", help="iteration (default: the last)")
    p.add_argument("--all", action="store_true", help="every evaluation checkpoint (the Fig. 6 learning curve)")
    p.add_argument("--trajectories", type=int, default=10)
    p.add_argument("--length", type=int, default=1000, help="iterations per test trajectory")
    p.add_argument("--test-seed", type=int, default=2018)
    p.add_argument("--sampling-draw", type=int, default=0, metavar="N", help="another draw of the sampled actions on "
                   "the same test trajectories (0: the protocol's): how much of a sampled RMSE is chance")
    p.add_argument("--online-actor", action="store_true", help="test θ, the actor as it acted in training, instead "
                   "of its moving average θ̄ (runs with learner.controller.actor_average_half_life > 0)")
    p.add_argument("--shared-actor-in-the-dark", action="store_true", help="test proprioception alone with Eq. 10's "
                   "shared actor even where the run learnt a policy for the dark (learner.controller.dark_policy_step)")
    p.add_argument("--vision-reference", action="store_true", help="the references also fit the supervised actor "
                   "to the vision-only test's inputs (the arm read as parked): the limit of vision alone")
    p.add_argument("--modes", default="sampled,greedy", help="action selection: sampled, greedy, or both (sampled,greedy)")
    p.add_argument("--conditions", default="vision_proprio,vision,proprio", help="test conditions to run")
    p.add_argument("--out-file", help="write the JSON here (default RUN/evaluation.json)")
    p.add_argument("--no-untrained", action="store_true", help="skip the untrained (iteration 0) reference")
    p.add_argument("--no-references", dest="references", action="store_false",
                   help="skip the oracle and supervised-actor references (evaluated at the last checkpoint chosen)")
    p.add_argument("--world-set", dest="world_overrides", action="append", default=[], metavar="world.KEY=VALUE",
                   help="test in a changed world, e.g. --world-set world.render.hand_texture=none (the learner is "
                        "the run's; the change is recorded in the JSON)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_evaluate)


def _expected_errors() -> dict[type, str]:
    """Failures a user causes and can fix, by type: shown as one line (exit 2), not as a traceback."""
    from pursuit.learn.checkpoint import CheckpointError
    from pursuit.learn.run_folder import RunFolderBusy
    from pursuit.world.render import MujocoUnavailable
    from pursuit.world.robot import RobotModelError
    from pursuit.world.workers import WorldProcessError

    return {ConfigError: "configuration error", CheckpointError: "checkpoint error", RunFolderBusy: "run folder busy",
            MujocoUnavailable: "renderer unavailable", RobotModelError: "robot model error",
            WorldProcessError: "world process failed"}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    if not args.verbose:
        logging.getLogger("OpenGL").setLevel(logging.WARNING)  # "No OpenGL_accelerate module loaded" on every run
    try:
        return args.func(args)
    except Exception as err:
        kind = _expected_kind(err)
        if kind is None or args.debug:
            raise
        print(f"pursuit: {kind}: {err}", file=sys.stderr)
        return 2


def _expected_kind(err: BaseException) -> str | None:
    """The kind of an expected failure, also when it is the cause of another (a study run that failed in a
    worker arrives as "study run ... failed" caused by the worker's error); None for anything else (a bug)."""
    if isinstance(err, ConfigError):  # the common case, without importing the modules that define the others
        return "configuration error"
    kinds = _expected_errors()
    while err is not None:
        kind = next((name for cls, name in kinds.items() if isinstance(err, cls)), None)
        if kind is not None:
            return kind
        err = err.__cause__
    return None


if __name__ == "__main__":
    sys.exit(main())
