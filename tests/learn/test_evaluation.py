"""Evaluation: the three conditions remove what they claim, and a run evaluates end to end."""

import json

import numpy as np
import pytest
import torch

import pursuit.learn.evaluate as ev
from pursuit.cli import main
from pursuit.learn.loop import init_learner, learner_step
from pursuit.learn.run_folder import hold_run_folder
from pursuit.learn.train import train

from .test_train_evaluate import short_config


def test_conditions_remove_what_they_claim(tmp_path, monkeypatch):
    cfg = short_config("train.iterations=40")
    seen = []
    real = ev.learner_step

    def spy(lcfg, st, windows, proprio, reset, **kw):
        seen.append((proprio.clone(), kw))
        return real(lcfg, st, windows, proprio, reset, **kw)

    monkeypatch.setattr(ev, "learner_step", spy)
    from pursuit.world.scene import World

    world = World(cfg.world, seed=0)
    try:
        learner = init_learner(cfg.learner, 0)
        case = ev.test_cases(ev.EvalConfig(n_trajectories=1, length_it=6), world)[0]
        rest = np.asarray(cfg.world.arm_rest.pose_deg, np.float32)
        for condition in ev.CONDITIONS:
            seen.clear()
            res = ev.run_case(world, ev.frozen_learner_config(cfg.learner), learner, case, condition, False, 0)
            assert np.isfinite(res["rmse"]) and res["target"].shape == (5, 2)
            assert res["expected"].shape == res["ideal"].shape == res["logit_sd"].shape == res["entropy"].shape == (5, 2)
            assert (res["entropy"] >= 0).all() and (res["entropy"] <= np.log(11) + 1e-5).all()  # nats of 11 actions
            assert ev.controller_summary([res])["entropy"] == pytest.approx(res["entropy"].mean())
            for k, (proprio, kw) in enumerate(seen):
                assert kw["learn"] is False
                assert kw["visual_off"] == (condition == "proprio")
                if condition == "vision":  # the arm reads as parked and still, the eye stays real
                    assert torch.equal(proprio[0, :4], torch.from_numpy(rest)) and not proprio[0, 4:12].any()
                else:
                    assert np.allclose(proprio[0, :4].numpy(), case.arm_deg[k], atol=1e-4)
        # the still eye from kinematics alone is what rendering the trajectory with the eye held still measures
        still = ev.run_case(world, ev.frozen_learner_config(cfg.learner), learner, case, "vision_proprio", True, 0,
                            still_eye=True)["rmse"]
        assert ev.still_eye_rmse(world, case) == pytest.approx(still, rel=1e-6)  # run_case keeps float32 traces
        assert ev.controller_summary([ev.run_case(world, ev.frozen_learner_config(cfg.learner), learner, case,
                                                 "vision_proprio", True, 0, still_eye=True)]) == {}
    finally:
        world.close()


def test_controller_summary_pools_the_gain_and_the_logit_sds_over_trajectories():
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(3):
        ideal = rng.normal(size=(400, 2))
        expected = ideal * np.array([0.7, -0.2]) + 0.1 * rng.normal(size=(400, 2)) + 0.3
        rows.append({"ideal": ideal, "expected": expected, "target": rng.normal(size=(400, 2)),
                     "logit_sd": np.array([[2.0, 0.5], [4.0, 1.5]])})
    gains = ev.controller_summary(rows)
    assert gains["gain_pan"] == pytest.approx(0.7, abs=0.02) and gains["gain_tilt"] == pytest.approx(-0.2, abs=0.02)
    assert gains["gain_corr_pan"] > 0.95 and gains["gain_corr_tilt"] < -0.8
    assert gains["logit_sd_visual"] == 3.0 and gains["logit_sd_proprio"] == 1.0  # mean over every step
    assert ev.controller_summary([]) == {}


def test_the_gain_splits_into_feedback_on_the_slip_and_feedforward_on_the_hands_acceleration():
    """An actor that accelerates by 0.3 x the slip just seen plus 0.8 x the hand's acceleration over the coming step
    (target[t] - target[t-1]) gets those two coefficients back, while the slip gain alone reads only the first."""
    rng = np.random.default_rng(1)
    rows = []
    for _ in range(4):
        target = np.cumsum(rng.normal(scale=0.2, size=(300, 2)), axis=0)  # a smooth hand: velocity as a random walk
        ideal = rng.normal(size=(300, 2))
        hand_acc = np.concatenate([np.zeros((1, 2)), np.diff(target, axis=0)])
        expected = 0.3 * ideal + 0.8 * hand_acc + 0.01 * rng.normal(size=(300, 2))
        rows.append({"ideal": ideal, "expected": expected, "target": target, "logit_sd": np.ones((300, 2))})
    gains = ev.controller_summary(rows)
    for axis in ("pan", "tilt"):
        assert gains[f"gain_feedback_{axis}"] == pytest.approx(0.3, abs=0.01)
        assert gains[f"gain_feedforward_{axis}"] == pytest.approx(0.8, abs=0.02)
        assert gains[f"gain_{axis}"] == pytest.approx(0.3, abs=0.05)  # the slip gain alone misses the feedforward


def test_visual_off_gives_constant_visual_input():
    cfg = short_config()
    st = init_learner(cfg.learner, 0)
    proprio = torch.zeros(1, 16)
    outs = []
    for seed in (1, 2):
        windows = torch.rand(1, 2, 55, 55, generator=torch.Generator().manual_seed(seed))
        d, _ = learner_step(cfg.learner, st, windows, proprio, torch.tensor([False]), learn=False, visual_off=True)
        outs.append(d.probs)
    assert torch.equal(outs[0], outs[1])  # different images, identical policy: vision is removed


def test_visual_dropout_blinds_the_actor_only_while_training(monkeypatch):
    """Rate 1: every training step's actor sees φ̃_v = 0, as in the proprioception-only test, while the critic keeps
    φ̃_v; at test time (learn=False) nothing is dropped, and rate 0 draws nothing from the policy stream."""
    from dataclasses import replace

    import pursuit.learn.loop as loop

    lcfg = short_config().learner
    seen = []
    real = loop.actor_forward
    monkeypatch.setattr(loop.feat, "normalise", lambda vcfg, norm, phi_v: torch.ones_like(phi_v))  # past warm-up
    monkeypatch.setattr(loop, "actor_forward", lambda acfg, theta, v, p: seen.append(v) or real(acfg, theta, v, p))
    proprio, reset = torch.zeros(1, 16), torch.tensor([False])
    windows = torch.rand(1, 2, 55, 55, generator=torch.Generator().manual_seed(1))

    def step(rate, **kw):
        seen.clear()
        _, new = learner_step(replace(lcfg, controller=replace(lcfg.controller, visual_dropout=rate)),
                              init_learner(lcfg, 0), windows, proprio, reset, **kw)
        return seen[0], new

    sighted, sighted_state = step(0.0)
    assert sighted.abs().sum() > 0
    blind, blind_state = step(1.0)
    assert not blind.any()
    assert torch.equal(blind_state.features_prev, sighted_state.features_prev)  # the critic's φ̃_v is kept
    assert torch.equal(step(1.0, learn=False)[0], sighted)  # never at test time
    ref = init_learner(lcfg, 0).policy_gens[0]
    torch.rand((1, 2), generator=ref, dtype=torch.float32)  # the default draws only the action's uniforms
    assert torch.equal(sighted_state.policy_gens[0].get_state(), ref.get_state())
    assert not torch.equal(step(0.5)[1].policy_gens[0].get_state(), ref.get_state())


def test_proprio_learns_blind_only_masks_its_pathway_on_sighted_steps():
    """With ``proprio_learns_blind_only`` the actor's gradient ψ has zeros on the proprioceptive pathway (W3..W5) on a
    sighted step and is otherwise the same as without it; on a blind step nothing changes; and the option refuses
    to run with no blind steps, where that pathway could never learn."""
    from dataclasses import replace

    from pursuit.config import ConfigError
    from pursuit.control.policy import PROPRIO_LAYERS, ActorLayout

    lcfg = short_config().learner
    windows = torch.rand(1, 2, 55, 55, generator=torch.Generator().manual_seed(1))
    proprio = torch.randn(1, 16, generator=torch.Generator().manual_seed(2))

    def psi(rate, only):
        cfg = replace(lcfg, controller=replace(lcfg.controller, visual_dropout=rate, proprio_learns_blind_only=only))
        st = init_learner(cfg, 0)
        for _ in range(3):  # past the normalisers' first sample, so that φ_p and the pathway's ψ are not zero
            _, st = learner_step(cfg, st, windows, proprio + torch.randn(1, 16, generator=st.policy_gens[0]),
                                 torch.tensor([False]))
        return st.psi_prev

    mask = ActorLayout.of(lcfg.controller.actor).mask(PROPRIO_LAYERS)
    plain, sighted = psi(1e-9, False), psi(1e-9, True)
    assert plain[..., mask].abs().sum() > 0
    assert not sighted[..., mask].any()
    assert torch.equal(sighted[..., ~mask], plain[..., ~mask])
    assert torch.equal(psi(1.0, True), psi(1.0, False))
    with pytest.raises(ConfigError, match="visual_dropout"):
        replace(lcfg.controller, proprio_learns_blind_only=True)


def test_evaluate_command(tmp_path, capsys):
    run = tmp_path / "run"
    train(run, short_config("train.iterations=40", "train.eval_every_it=20"), progress=False)
    code = main(["evaluate", str(run), "--trajectories", "2", "--length", "12", "--json"])
    assert code == 0
    out = json.loads((run / "evaluation.json").read_text())
    ck = out["checkpoints"]
    assert set(ck) == {"0", "40"}
    for key in ("vision_proprio/sampled", "vision/greedy", "proprio/sampled", "still_eye", "supervised/sampled",
                "supervised_proprio/greedy", "distilled_proprio/sampled"):
        assert len(ck["40"][key]["per_trajectory"]) == 2 and np.isfinite(ck["40"][key]["mean"])
    # another draw of the sampled actions: the same trajectories, so greedy is unchanged and sampled is not
    # (--modes both is the default's two modes, as its help says)
    assert main(["evaluate", str(run), "--trajectories", "2", "--length", "12", "--no-untrained", "--conditions",
                 "vision_proprio", "--sampling-draw", "1", "--shared-actor-in-the-dark", "--vision-reference",
                 "--modes", "both", "--out-file", str(tmp_path / "draw1.json")]) == 0
    assert "feedback / feedforward pan" in capsys.readouterr().out  # the gain's split, printed beside the RMSE
    draw = json.loads((tmp_path / "draw1.json").read_text())
    assert draw["protocol"]["sampling_draw"] == 1 and out["protocol"]["sampling_draw"] == 0
    assert draw["protocol"]["shared_actor_in_the_dark"] and not out["protocol"]["shared_actor_in_the_dark"]
    again = draw["checkpoints"]["40"]
    assert draw["protocol"]["vision_reference"] and "supervised_vision/greedy" in again
    assert "supervised_vision/greedy" not in ck["40"]
    assert again["vision_proprio/greedy"] == ck["40"]["vision_proprio/greedy"]
    assert again["still_eye"] == ck["40"]["still_eye"]
    assert again["vision_proprio/sampled"]["per_trajectory"] != ck["40"]["vision_proprio/sampled"]["per_trajectory"]
    assert ck["40"]["proprio_actor"] == "shared_eq10" and "proprio_actor" not in again  # who acted in the dark
    assert main(["evaluate", str(run), "--modes", "fast"]) == 2  # an unknown mode is refused by name
    assert "--modes takes sampled, greedy, sampled,greedy or both, got 'fast'" in capsys.readouterr().err
    with hold_run_folder(run, "train"):  # a busy folder is refused with the way round it
        assert main(["evaluate", str(run), "--trajectories", "1", "--length", "4"]) == 2
        err = capsys.readouterr().err
        assert "in use by PID" in err and "or give --out-file outside the run folder" in err
        assert main(["evaluate", str(run), "--trajectories", "1", "--length", "4", "--no-untrained", "--no-references",
                     "--conditions", "vision_proprio", "--modes", "greedy", "--out-file", str(tmp_path / "beside.json")]) == 0
        assert "vision_proprio/greedy" in json.loads((tmp_path / "beside.json").read_text())["checkpoints"]["40"]


def test_evaluate_in_a_changed_world(tmp_path, capsys, monkeypatch):
    """--world-set tests the run's learner in another world (here: the textured hand) and says so in the JSON."""
    import pursuit.world.scene as scene

    worlds = []

    class Recording(scene.World):
        def __init__(self, cfg, seed, **kw):
            worlds.append(cfg)
            super().__init__(cfg, seed, **kw)

    monkeypatch.setattr(scene, "World", Recording)
    run = tmp_path / "run"
    train(run, short_config("train.iterations=20", "train.eval_every_it=20"), progress=False)
    args = ["evaluate", str(run), "--trajectories", "1", "--length", "8", "--no-untrained", "--no-references",
            "--modes", "sampled", "--conditions", "vision_proprio"]
    assert main(args + ["--out-file", str(tmp_path / "plain.json")]) == 0
    assert main(args + ["--out-file", str(tmp_path / "skin.json"),
                        "--world-set", "world.render.hand_texture=dead_leaves"]) == 0
    plain, skin = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("plain", "skin"))
    assert skin["protocol"]["world_overrides"] == ["world.render.hand_texture=dead_leaves"]
    assert plain["protocol"]["world_overrides"] == []
    assert [w.render.hand_texture for w in worlds] == ["none", "dead_leaves"]
    assert main(args + ["--world-set", "seed=3"]) == 2
    assert "keys start with 'world.'" in capsys.readouterr().err


def test_evaluations_test_the_average_of_theta_when_it_is_kept(tmp_path):
    """evaluate_learner and the study's analyses (load_run_checkpoint) test θ̄ with actor_average_half_life > 0."""
    from dataclasses import replace

    from pursuit.experiments.analyses import load_run_checkpoint
    from pursuit.learn.evaluate import evaluated_learner
    from pursuit.learn.loop import init_learner

    averaged = short_config("learner.controller.actor_average_half_life=10")
    st = init_learner(averaged.learner, 0)
    st = replace(st, nac=replace(st.nac, theta_average=st.nac.theta + 1.0))
    assert torch.equal(evaluated_learner(averaged.learner, st).nac.theta, st.nac.theta_average)
    assert evaluated_learner(short_config().learner, st).nac.theta is st.nac.theta
    train(tmp_path / "run", replace(averaged, train=replace(averaged.train, iterations=30)), progress=False)
    _, loaded, _ = load_run_checkpoint(tmp_path / "run")
    assert torch.equal(loaded.nac.theta, loaded.nac.theta_average)
    assert not torch.equal(loaded.nac.theta, st.nac.theta)


def test_online_actor_tests_theta_instead_of_its_average(monkeypatch):
    """EvalConfig.online_actor (``pursuit evaluate --online-actor``): θ as it acted in training, paired with θ̄ of
    the same checkpoint on the same trajectories."""
    from dataclasses import replace

    averaged = short_config("learner.controller.actor_average_half_life=10")
    st = init_learner(averaged.learner, 0)
    st = replace(st, nac=replace(st.nac, theta_average=st.nac.theta + 1.0))
    tested = []
    monkeypatch.setattr(ev, "test_cases", lambda ecfg, world: [None])
    monkeypatch.setattr(ev, "still_eye_rmse", lambda world, case: 1.0)
    monkeypatch.setattr(ev, "run_case", lambda world, cfg, learner, *a: tested.append(learner.nac.theta) or {"rmse": 0.5})
    for online, expected in ((False, st.nac.theta_average), (True, st.nac.theta)):
        tested.clear()
        ev.evaluate_learner(None, averaged.learner, st, ev.EvalConfig(n_trajectories=1, online_actor=online),
                            modes=("greedy",), conditions=("vision_proprio",))
        assert len(tested) == 1 and torch.equal(tested[0], expected)


def test_read_arm_as_parked_replaces_the_arm_and_keeps_the_eye():
    from pursuit.senses.proprio import N_ARM_READINGS, N_PROPRIO, read_arm_as_parked

    readings = np.random.default_rng(0).normal(size=(3, N_PROPRIO)).astype(np.float32)
    parked = read_arm_as_parked(readings, (1.0, 2.0, 3.0, 4.0))
    assert np.array_equal(parked[:, :4], np.tile([1.0, 2.0, 3.0, 4.0], (3, 1)))
    assert not parked[:, 4:N_ARM_READINGS].any()
    assert np.array_equal(parked[:, N_ARM_READINGS:], readings[:, N_ARM_READINGS:])  # the eye's stay real
    assert not np.array_equal(readings, parked)  # a copy: the input is untouched
    assert np.array_equal(read_arm_as_parked(parked, (1.0, 2.0, 3.0, 4.0)), parked)


@pytest.mark.parametrize("rate", [0.0, 0.5, 1.0])
def test_arm_dropout_reads_the_arm_as_parked_on_that_share_of_training_steps(tmp_path, monkeypatch, rate):
    """``train.arm_dropout``: the learner gets the vision-only test's arm readings (parked pose, no motion) with that
    probability per step, in both session types, the eye's readings untouched; 0 changes nothing."""
    import pursuit.learn.train as tr
    from pursuit.senses.proprio import N_ARM_READINGS

    cfg = short_config("train.iterations=120", f"train.arm_dropout={rate}")
    raw, given = [], []
    real_obs, real_decide = tr.observation_tensors, tr.learner_decide

    def observe(steps):
        out = real_obs(steps)
        raw.append(out[1].clone())
        return out

    def decide(lcfg, st, windows, proprio, *args, **kw):
        given.append(proprio.clone())
        return real_decide(lcfg, st, windows, proprio, *args, **kw)

    monkeypatch.setattr(tr, "observation_tensors", observe)
    monkeypatch.setattr(tr, "learner_decide", decide)
    train(tmp_path / "run", cfg, progress=False)
    raw, given = torch.cat(raw), torch.cat(given)
    rest = torch.tensor(cfg.world.arm_rest.pose_deg)
    parked = (given[:, :4] == rest).all(-1) & (given[:, 4:N_ARM_READINGS] == 0).all(-1)
    moving = ~((raw[:, :4] - rest).abs().lt(1e-4).all(-1) & (raw[:, 4:N_ARM_READINGS] == 0).all(-1))
    assert moving.sum() > 30  # the arm babbles in view in part of the run, so there is something to replace
    assert torch.equal(given[:, N_ARM_READINGS:], raw[:, N_ARM_READINGS:])
    assert torch.equal(given[~parked], raw[~parked])
    share = float(parked[moving].float().mean())
    assert share == pytest.approx(rate, abs=0.15) and (share in (0.0, 1.0)) == (rate in (0.0, 1.0))


def test_the_policy_for_the_dark_learns_beside_the_actor_and_acts_only_in_the_dark(monkeypatch):
    """With ``dark_policy_step`` > 0 training is exactly as without it (the dark policy never acts, draws nothing)
    except that θ_D moves; the proprioception-only test acts with θ_D, the sighted test with θ; off, θ_D stays."""
    from dataclasses import replace

    import pursuit.learn.loop as loop
    from pursuit.control.dark import dark_forward

    real = loop.feat.normalise  # past the warm-up, where φ̃_v is 0 and the teacher equals the dark policy; the
    # offset makes the visual pathway's share of the logits large enough (KL ~2e-3) to stand clear of round-off
    monkeypatch.setattr(loop.feat, "normalise", lambda vcfg, norm, phi_v: real(vcfg, norm, phi_v) + 1 + phi_v / 10)
    lcfg = short_config().learner
    dark_cfg = replace(lcfg, controller=replace(lcfg.controller, dark_policy_step=0.05))
    windows = torch.rand(1, 2, 55, 55, generator=torch.Generator().manual_seed(1))

    def train_steps(cfg):
        st, gen = init_learner(cfg, 0), torch.Generator().manual_seed(2)
        for _ in range(4):
            decision, st = learner_step(cfg, st, windows, torch.randn(1, 16, generator=gen), torch.tensor([False]))
        return decision, st

    (plain_decision, plain), (dark_decision, dark) = train_steps(lcfg), train_steps(dark_cfg)
    assert np.array_equal(plain_decision.actions, dark_decision.actions)
    for name in ("theta", "advantage", "critic", "theta_average"):
        assert torch.equal(getattr(plain.nac, name), getattr(dark.nac, name)), name
    assert torch.equal(plain.nac.dark_theta, init_learner(lcfg, 0).nac.dark_theta)
    assert not torch.equal(dark.nac.dark_theta, plain.nac.dark_theta)
    assert float(dark_decision.diagnostics["dark_kl"][0]) > 1e-4  # the teacher sees phi_v, the dark policy does not

    proprio = torch.randn(1, 16, generator=torch.Generator().manual_seed(3))
    blind, after = learner_step(dark_cfg, dark, windows, proprio, torch.tensor([False]), learn=False, visual_off=True)
    phi_p = after.features_prev[:, lcfg.controller.actor.n_visual:]
    torch.testing.assert_close(blind.probs, dark_forward(dark_cfg.controller, dark.nac, phi_p).probs)
    sighted, _ = learner_step(dark_cfg, dark, windows, proprio, torch.tensor([False]), learn=False)
    same, _ = learner_step(lcfg, dark, windows, proprio, torch.tensor([False]), learn=False)
    assert torch.equal(sighted.probs, same.probs)


def test_the_policy_for_the_dark_can_drive_the_blind_steps_and_theta_then_skips_them(monkeypatch):
    """With ``dark_policy_drives_blind`` a blind training step acts with θ_D on φ̃_v = 0 and gives θ nothing to
    learn (ψ = 0, no entropy step), while θ_D still learns; it refuses to run without blind steps or θ_D."""
    from dataclasses import replace

    import pursuit.learn.loop as loop
    from pursuit.config import ConfigError
    from pursuit.control.dark import dark_forward

    real = loop.feat.normalise  # past the warm-up, where φ̃_v is 0 and the teacher equals the dark policy
    monkeypatch.setattr(loop.feat, "normalise", lambda vcfg, norm, phi_v: real(vcfg, norm, phi_v) + phi_v / 10)
    lcfg = short_config().learner
    cfg = replace(lcfg, controller=replace(lcfg.controller, dark_policy_step=0.05, visual_dropout=1.0,
                                           dark_policy_drives_blind=True))
    windows = torch.rand(1, 2, 55, 55, generator=torch.Generator().manual_seed(1))
    st, gen = init_learner(cfg, 0), torch.Generator().manual_seed(2)
    st = replace(st, nac=replace(st.nac, dark_theta=st.nac.dark_theta * 3))  # θ_D and θ act differently
    for _ in range(3):
        before = st
        decision, st = learner_step(cfg, st, windows, torch.randn(1, 16, generator=gen), torch.tensor([False]))
    phi_p = st.features_prev[:, lcfg.controller.actor.n_visual:]
    torch.testing.assert_close(decision.probs, dark_forward(cfg.controller, before.nac, phi_p).probs)
    assert not st.psi_prev.any()
    assert torch.equal(st.nac.theta, before.nac.theta)  # the vanilla rule with ψ = 0, and no entropy step
    assert not torch.equal(st.nac.dark_theta, before.nac.dark_theta)
    for bad in ({"visual_dropout": 0.0}, {"dark_policy_step": 0.0}):
        with pytest.raises(ConfigError, match="dark_policy_drives_blind"):
            replace(cfg.controller, **bad)


def test_the_dark_test_of_a_run_with_a_dark_policy_can_use_the_shared_actor():
    """``shared_actor_in_the_dark`` gives the P test that the run would have had without its policy for the dark,
    and the result says which network acted."""
    from dataclasses import replace

    from pursuit.world.scene import World

    cfg = short_config()
    lcfg = cfg.learner
    dark = replace(lcfg, controller=replace(lcfg.controller, dark_policy_step=0.05))
    learner = init_learner(dark, 0)
    learner = replace(learner, nac=replace(learner.nac, dark_theta=learner.nac.dark_theta + 0.5))  # acts differently
    world = World(cfg.world, seed=0)
    try:
        def p_test(run_cfg, **kw):
            out = ev.evaluate_learner(world, run_cfg, learner, ev.EvalConfig(n_trajectories=1, length_it=15, **kw),
                                      modes=("sampled",), conditions=("proprio",))
            return out["proprio/sampled"]["per_trajectory"], out["proprio_actor"], out["proprio/sampled"]

        with_dark, shared, plain = p_test(dark), p_test(dark, shared_actor_in_the_dark=True), p_test(lcfg)
    finally:
        world.close()
    assert (with_dark[1], shared[1], plain[1]) == ("dark_policy", "shared_eq10", "shared_eq10")
    assert shared[0] == plain[0] and with_dark[0] != plain[0]
    # the teacher's KL from θ_D on the dark test's own states: reported where the run has a policy for the dark
    assert with_dark[2]["dark_teacher_kl"] > 0 and "dark_teacher_kl" not in plain[2] | shared[2]


def test_the_references_in_the_dark_are_the_fitted_actors_not_the_runs_policy_for_the_dark(monkeypatch):
    """A run with a policy for the dark gets the same supervised and distilled P references as the same learner
    without one: a fitted actor replaces θ, so θ_D must not act for it in the dark. ``vision_reference`` adds a
    supervised actor fitted and tested with the arm read as parked (its recording is not the V+P one)."""
    from dataclasses import replace

    import pursuit.learn.references as refs
    from pursuit.learn.references import SupervisedConfig, record
    from pursuit.senses.proprio import read_arm_as_parked
    from pursuit.world.scene import World

    cfg = short_config()
    lcfg = cfg.learner
    dark = replace(lcfg, controller=replace(lcfg.controller, dark_policy_step=0.05))
    learner = init_learner(dark, 0)
    learner = replace(learner, nac=replace(learner.nac, dark_theta=learner.nac.dark_theta + 0.5))  # acts differently
    ecfg = ev.EvalConfig(n_trajectories=1, length_it=15)
    world = World(cfg.world, seed=0)
    try:
        def references(run_cfg, **kw):
            return ev.reference_rmses(world, ev.frozen_learner_config(run_cfg), learner, replace(ecfg, **kw),
                                      ev.test_cases(ecfg, world), ("sampled",),
                                      scfg=SupervisedConfig(n_trajectories=1, length_it=15, epochs=2))

        with_dark, plain = references(dark, vision_reference=True), references(lcfg)
        inputs = {False: [], True: []}  # what the frozen learner was given while recording, arm real or parked
        for parked in inputs:
            def capture(cfg, st, windows, proprio, *a, _to=inputs[parked], **kw):
                _to.append(proprio.clone())
                return learner_step(cfg, st, windows, proprio, *a, **kw)

            monkeypatch.setattr(refs, "learner_step", capture)
            record(world, ev.frozen_learner_config(lcfg), learner, ev.test_cases(ecfg, world), 0.3, 7, arm_parked=parked)
    finally:
        world.close()
    for name in ("supervised_proprio/sampled", "distilled_proprio/sampled", "supervised/sampled", "oracle"):
        assert with_dark[name]["per_trajectory"] == plain[name]["per_trajectory"], name
    assert np.isfinite(with_dark["supervised_vision/sampled"]["mean"]) and "supervised_vision/sampled" not in plain
    rest = np.asarray(cfg.world.arm_rest.pose_deg, np.float32)
    assert torch.equal(inputs[True][0], torch.from_numpy(read_arm_as_parked(inputs[False][0].numpy(), rest)))
    assert not torch.equal(inputs[True][0], inputs[False][0])
