"""Experiments, stage-2 health (docs/tuning.md §0 item 2, §9.2-9.3): is the stage-2 GASSOM collapsed, dead or alive?

* :func:`stage2_health`: per scale, the mean pairwise subspace overlap of the stage-2 bases (0 orthogonal,
  1 identical; random 2-D subspaces of R^D give ~2/D) from a checkpoint alone.
* :func:`babble_health`: runs the frozen learner (no learning of any kind, as ``learn/evaluate.py`` tests it) in a
  World for n iterations and counts, per scale, the nodes that win (argmax posterior) at least once, with the mean
  posterior entropy, the winner-switch rate and how concentrated the wins are. docs/tuning.md §9.2 warns that a low
  overlap alone is not health, and that "live" nodes can be near-identical copies winning ties at random
  (switch rate 0.5-0.95), hence the extra numbers.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import torch

from pursuit.encoder import pathway
from pursuit.encoder import stage2 as s2
from pursuit.encoder.diagnostics import mean_overlap
from pursuit.learn.evaluate import frozen_learner_config
from pursuit.learn.loop import learner_step, observation_tensors
from pursuit.world.schedule import session_type

SCALES = ("fine", "coarse")


def stage2_health(run_cfg: Any, learner_state: Any) -> dict[str, Any]:
    """Checkpoint-only stage-2 numbers.

    Returns:
        dict: ``overlap`` [fine, coarse] mean pairwise overlap ‖B_iᵀB_j‖²_F / 2 over i ≠ j, ``random_overlap``
        (2/D, the level of random subspaces in the bases' dimension D), ``phase`` (warmup / burnin / learn),
        ``learn_step`` and ``stage2_it``.
    """
    st = learner_state.encoder.stage2
    if st is None:
        raise ValueError("this learner has no stage 2 (sparse-coding pathway)")
    bases = st.gassom.bases  # (S,M,D,2): overlaps are invariant to the isometric lifts (span form, PCA-reduced input)
    c2 = pathway.stage2_config(run_cfg.learner.encoder)
    return {
        "overlap": [float(v) for v in mean_overlap(bases)],
        "random_overlap": bases.shape[-1] / bases.shape[2],
        "phase": s2.phase(c2, st), "learn_step": int(st.gassom.step[0]), "stage2_it": int(st.it),
    }


def _first_iteration_of(run_cfg: Any, kind: int) -> int:
    sched = run_cfg.world.schedule
    return 0 if session_type(sched, 0) == kind else sched.session_it


def babble_health(world: Any, run_cfg: Any, learner_state: Any, n_it: int = 1000, act: bool = False,
                  greedy: bool = False, session: int | None = 2) -> dict[str, Any]:
    """Run the frozen learner for ``n_it`` iterations and measure how the stage-2 nodes are used.

    Nothing learns (``frozen_learner_config`` and ``learner_step(..., learn=False)``); the stage-2 iteration
    counter still advances (belief resets every ``belief_reset_it``), and a checkpoint still in its warm-up /
    burn-in phase keeps seeing the un-whitened input, as it would in training.

    Args:
        world: a ``pursuit.world.scene.World`` (restarted here at the first iteration of ``session``).
        run_cfg: the run's ``RunConfig``.
        learner_state: a ``LearnerState`` (not modified; a copy of the encoder's counters is advanced).
        n_it: iterations.
        act: True: the policy moves the eye (sampled, or ``greedy``); False: the eye is held still.
        session: 2 = arm babbling in view, 1 = moving plane, arm parked; None: continue where ``world`` is.

    Returns:
        dict of per-scale lists [fine, coarse]: ``live`` (nodes winning ≥ 1x), ``entropy`` (mean posterior
        entropy, nats; ln M = flat), ``switch_rate`` (mean fraction of streams whose winner changed), ``top_share``
        (the most frequent winner's share of all wins), ``effective_winners`` (exp of the entropy of the win
        distribution); plus ``n_nodes``, ``max_entropy`` (ln M), ``n_it``, ``act``.
    """
    cfg = frozen_learner_config(run_cfg.learner)
    enc = learner_state.encoder
    _, st2 = s2.reset_window(enc.stage2)
    learner = replace(learner_state, encoder=replace(enc, stage2=st2))
    if session is not None:
        world.start(world.seed, iteration=_first_iteration_of(run_cfg, session))
    step = world.observe()
    ent, sw = [], []
    for _ in range(n_it):
        windows, proprio, reset = observation_tensors([step])
        decision, learner = learner_step(cfg, learner, windows, proprio, reset, learn=False, act=act, greedy=greedy)
        ent.append(decision.diagnostics["s2_entropy"][0])  # (S,) of the one trial
        sw.append(decision.diagnostics["s2_switch_rate"][0])
        step = world.step(decision.actions[0])
    wins = learner.encoder.stage2.win_counts.double()  # (S,M)
    share = wins / wins.sum(-1, keepdim=True).clamp_min(1)
    win_entropy = -(share * share.clamp_min(1e-30).log()).sum(-1)
    m = wins.shape[-1]
    return {
        "live": [int(v) for v in (wins > 0).sum(-1)], "entropy": [float(v) for v in torch.stack(ent).mean(0)],
        "switch_rate": [float(v) for v in torch.stack(sw).mean(0)],
        "top_share": [float(v) for v in share.amax(-1)],
        "effective_winners": [float(v) for v in win_entropy.exp()],
        "n_nodes": m, "max_entropy": math.log(m), "n_it": n_it, "act": act,
        "win_counts": wins.to(torch.int64).numpy(),
    }


def format_health(health: dict[str, Any], babble: dict[str, Any] | None = None) -> str:
    """One line per scale for logs and reports."""
    lines = []
    for i, name in enumerate(SCALES):
        text = f"{name}: overlap {health['overlap'][i]:.3f} (random {health['random_overlap']:.4f})"
        if babble is not None:
            text += (f", live {babble['live'][i]}/{babble['n_nodes']}, entropy {babble['entropy'][i]:.2f}"
                     f"/{babble['max_entropy']:.2f}, switch {babble['switch_rate'][i]:.2f}, top share "
                     f"{babble['top_share'][i]:.3f}, effective winners {babble['effective_winners'][i]:.1f}")
        lines.append(text)
    return "\n".join(lines)


__all__ = ["babble_health", "format_health", "stage2_health"]


def analyse_checkpoint(path: str, out_dir: str, n_it: int = 1000, act: bool = False, seed: int = 123) -> dict:
    """Stage-2 health and grating tuning of one evaluation checkpoint (``pursuit stage2``).

    Writes ``tuning_{scale}_itNNNNNNN.{png,pdf,csv}`` and ``stage2_itNNNNNNN.json`` into ``out_dir``.
    """
    import json
    from pathlib import Path

    from pursuit.config import from_dict
    from pursuit.experiments import tuning
    from pursuit.learn.checkpoint import load_checkpoint
    from pursuit.learn.run import load_learner_state
    from pursuit.learn.run_config import RunConfig
    from pursuit.world.scene import World

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = load_checkpoint(path, kind="evaluation")
    cfg, learner = from_dict(RunConfig, data["config"]), load_learner_state(data["learner"])
    tag = f"it{int(data['iteration']):07d}"
    result: dict = {"iteration": int(data["iteration"]), "health": stage2_health(cfg, learner)}
    grating = tuning.GratingConfig()
    responses = tuning.grating_responses(cfg, learner, grating)
    for scale in ("fine", "coarse"):
        tuned = tuning.grating_tuning(cfg, learner, scale, grating, responses=responses)
        tuning.plot_tuning(tuned, out / f"tuning_{scale}_{tag}.png")
        result[f"tuning_{scale}"] = tuned["summary"]
    world = World(cfg.world, seed=seed)
    try:
        babble = babble_health(world, cfg, learner, n_it=n_it, act=act)
    finally:
        world.close()
    babble.pop("win_counts", None)
    result["babble"] = babble
    (out / f"stage2_{tag}.json").write_text(json.dumps(result, indent=1, default=_plain))
    return result


def _plain(value: Any) -> Any:
    """JSON fallback for tensors and NumPy values."""
    return value.tolist() if hasattr(value, "tolist") else str(value)
