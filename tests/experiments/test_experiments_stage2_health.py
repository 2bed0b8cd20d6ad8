"""Stage-2 health: overlap from a checkpoint, and node usage under frozen inference in a small World."""

import math
from dataclasses import replace

import pytest
import torch

from pursuit.encoder import gassom as gs
from pursuit.experiments.stage2_health import babble_health, format_health, stage2_health
from pursuit.learn.loop import init_learner
from pursuit.learn.run_config import RunConfig
from pursuit.world.scene import World, WorldConfig
from pursuit.world.schedule import ScheduleConfig
from pursuit.world.textures import TextureConfig

M = 4


def _tiny_run() -> RunConfig:
    cfg = RunConfig()
    enc = cfg.learner.encoder
    enc = replace(enc, architecture="no_prediction", stage2=replace(enc.stage2, n_nodes=M, burnin_it=3))
    ctrl = cfg.learner.controller
    ctrl = replace(ctrl, actor=replace(ctrl.actor, n_visual=2 * M))
    world = WorldConfig(schedule=ScheduleConfig(session_it=20, reset_it=10),
                        textures=TextureConfig(source="dead_leaves", n_dead_leaves=2))
    return replace(cfg, world=world, learner=replace(cfg.learner, encoder=enc, controller=ctrl))


def _with_bases(learner, bases):
    g = learner.encoder.stage2.gassom
    learner.encoder.stage2.gassom = gs.GassomState(bases=bases, trans=g.trans, trans_stats=g.trans_stats,
                                                   step=g.step)
    return learner


def test_overlap_identical_and_orthogonal_subspaces():
    cfg = _tiny_run()
    learner = init_learner(cfg.learner, seed=0)
    d = learner.encoder.stage2.gassom.bases.shape[2]
    eye = torch.eye(d)
    same = eye[:, :2].expand(2, M, d, 2).clone()
    assert stage2_health(cfg, _with_bases(learner, same))["overlap"] == pytest.approx([1.0, 1.0])
    ortho = torch.stack([eye[:, 2 * j:2 * j + 2] for j in range(M)]).expand(2, M, d, 2).clone()
    h = stage2_health(cfg, _with_bases(learner, ortho))
    assert h["overlap"] == pytest.approx([0.0, 0.0], abs=1e-7)
    assert h["random_overlap"] == pytest.approx(2 / d)
    assert h["phase"] == "burnin"


@pytest.mark.parametrize("act", [False, True])
def test_babble_health_counts_winners_without_learning(act):
    cfg = _tiny_run()
    learner = init_learner(cfg.learner, seed=0)
    before = {k: v.clone() for k, v in vars(learner.encoder.stage2.gassom).items()}
    it_before = int(learner.encoder.stage2.it)
    world = World(cfg.world, seed=1)
    try:
        res = babble_health(world, cfg, learner, n_it=6, act=act)
    finally:
        world.close()
    assert int(learner.encoder.stage2.it) == it_before  # the caller's state is untouched
    for k, v in vars(learner.encoder.stage2.gassom).items():
        assert torch.equal(v, before[k])
    assert res["win_counts"].sum(-1).tolist() == [6 * 100, 6 * 100]  # one winner per patch stream and step
    assert all(1 <= n <= M for n in res["live"])
    assert res["live"] == [int((w > 0).sum()) for w in res["win_counts"]]
    assert all(0.0 <= e <= math.log(M) + 1e-6 for e in res["entropy"])
    assert all(0.0 <= s <= 1.0 for s in res["switch_rate"])
    assert all(1.0 - 1e-6 <= e <= n + 1e-6 for e, n in zip(res["effective_winners"], res["live"]))
    assert "live" in format_health(stage2_health(cfg, learner), res)
