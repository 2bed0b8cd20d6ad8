"""Checkpoint files: round trip, atomicity, and clear errors for bad files."""

import pytest
import torch

from pursuit.learn.checkpoint import CheckpointError, load_checkpoint, save_checkpoint


def test_round_trip_weights_only(tmp_path):
    p = tmp_path / "c.pt"
    save_checkpoint(p, {"x": torch.arange(3), "meta": {"it": 5, "s": "a"}}, kind="resume", architecture="predictive")
    data = load_checkpoint(p, kind="resume", architecture="predictive")
    assert torch.equal(data["x"], torch.arange(3)) and data["meta"] == {"it": 5, "s": "a"}
    torch.load(p, weights_only=True)  # loadable without our code paths
    assert not list(tmp_path.glob("*.tmp"))


def test_errors_name_the_problem(tmp_path):
    p = tmp_path / "c.pt"
    save_checkpoint(p, {"x": torch.zeros(1000)}, kind="resume", architecture="predictive")
    with pytest.raises(CheckpointError, match="architecture 'predictive'.*'sparse_coding'"):
        load_checkpoint(p, kind="resume", architecture="sparse_coding")
    with pytest.raises(CheckpointError, match="'resume' checkpoint, expected 'evaluation'"):
        load_checkpoint(p, kind="evaluation")
    truncated = tmp_path / "t.pt"
    truncated.write_bytes(p.read_bytes()[:200])
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load_checkpoint(truncated, kind="resume")
    foreign = tmp_path / "f.pt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(CheckpointError, match="not a pursuit checkpoint"):
        load_checkpoint(foreign, kind="resume")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt", kind="resume")


def test_a_version_1_checkpoint_in_the_layout_before_the_trial_axis_loads_as_the_same_learner(tmp_path):
    """learn/migrate.py: the old layouts (one step counter for all scales, one reset flag per env, statistics and
    policy stream without a trial axis, no E[δ²], no moving average of θ, no dark policy, no stage-2 lift, no advantage model or previous action) are
    brought to version 6 on reading;
    nothing else changes."""
    from pursuit.learn.checkpoint import FORMAT
    from pursuit.learn.loop import init_learner, learner_step
    from pursuit.learn.run import learner_state_dict, load_learner_state
    from pursuit.world.eye import NO_OP

    from .test_train_evaluate import short_config

    lcfg = short_config().learner
    st = init_learner(lcfg, 0)
    windows = torch.rand(1, 2, 55, 55, generator=torch.Generator().manual_seed(1))
    for _ in range(3):  # counters and statistics past their initial values
        _, st = learner_step(lcfg, st, windows, torch.randn(1, 16, generator=st.policy_gens[0]), torch.tensor([False]))
    new = learner_state_dict(st)
    added = ("td_sq_ema", "theta_average", "dark_theta", "action_model", "action_sq_ema")
    old = {**{k: v for k, v in new.items() if k != "actions_prev"}, "policy_gen": new["policy_gen"][0],
           "nac": {k: v for k, v in new["nac"].items() if k not in added}}
    for name in ("visual_norm", "proprio_norm"):
        old[name] = {**new[name], "mean": new[name]["mean"][0], "var": new[name]["var"][0], "count": new[name]["count"][0]}
    enc = dict(new["encoder"])
    enc["predictor"] = {**enc["predictor"], "step": enc["predictor"]["step"][0]}
    enc["stage2"] = {**{k: v for k, v in enc["stage2"].items() if k != "lift"}, "cov_count": enc["stage2"]["cov_count"][0],
                     "fresh": enc["stage2"]["fresh"][:, 0]}
    old["encoder"] = enc
    path = tmp_path / "v1.pt"
    torch.save({"format": FORMAT, "version": 1, "kind": "evaluation", "architecture": "predictive", "learner": old}, path)

    data = load_checkpoint(path, kind="evaluation")
    assert data["version"] == 6
    loaded = learner_state_dict(load_learner_state(data["learner"]))
    assert not loaded["nac"]["td_sq_ema"].any()  # E[δ²] starts at 0, as in a new run
    assert torch.equal(loaded["nac"]["theta_average"], loaded["nac"]["theta"])  # the average starts at θ
    assert torch.equal(loaded["nac"]["dark_theta"], loaded["nac"]["theta"])  # so does the dark policy
    assert not loaded["nac"]["action_model"].any() and bool((loaded["actions_prev"] == NO_OP).all())
    for name in added:
        loaded["nac"][name] = new["nac"][name]
    loaded["actions_prev"] = new["actions_prev"]

    def flat(d, prefix=""):
        for k, v in d.items():
            yield from flat(v, f"{prefix}{k}.") if isinstance(v, dict) else [(prefix + k, v)]

    a, b = dict(flat(new)), dict(flat(loaded))
    assert a.keys() == b.keys()
    def same(x, y):
        return x is None and y is None or x is not None and y is not None and x.shape == y.shape and torch.equal(x, y)

    assert [k for k in a if not same(a[k], b[k])] == []


def test_a_checkpoint_of_a_newer_format_is_refused_naming_the_versions(tmp_path):
    from pursuit.learn.checkpoint import FORMAT

    path = tmp_path / "v9.pt"
    torch.save({"format": FORMAT, "version": 9, "kind": "resume"}, path)
    with pytest.raises(CheckpointError, match="format version 9; this pursuit reads versions 1 to 6"):
        load_checkpoint(path, kind="resume")


@pytest.mark.parametrize("version, added", [(2, ("theta_average", "dark_theta")), (3, ("dark_theta",))])
def test_an_older_checkpoint_gets_the_fields_added_since_at_theta(tmp_path, version, added):
    """Version 3 added the moving average of θ, version 4 the policy for the dark; a file without them gets each
    as a copy of its θ, and keeps everything it has."""
    from pursuit.learn.checkpoint import FORMAT
    from pursuit.learn.loop import init_learner
    from pursuit.learn.run import learner_state_dict

    from .test_train_evaluate import short_config

    new = learner_state_dict(init_learner(short_config().learner, 0))
    new["nac"]["theta"] = new["nac"]["theta"] + 1.0  # θ has moved away from where the new fields would start
    old = {**new, "nac": {k: v for k, v in new["nac"].items() if k not in added}}
    path = tmp_path / f"v{version}.pt"
    torch.save({"format": FORMAT, "version": version, "kind": "resume", "architecture": "predictive",
                "learner": old}, path)
    data = load_checkpoint(path, kind="resume")
    assert data["version"] == 6
    for name, value in data["learner"]["nac"].items():
        assert torch.equal(value, new["nac"]["theta"] if name in added else new["nac"][name]), name


def test_a_version_4_checkpoint_gets_the_empty_stage2_lift_of_the_full_input(tmp_path):
    """Version 5 added the lift of the PCA-reduced stage-2 input; a version-4 file (trained on the full input) loads
    with an empty one and is otherwise unchanged."""
    from pursuit.learn.checkpoint import FORMAT
    from pursuit.learn.loop import init_learner
    from pursuit.learn.run import learner_state_dict, load_learner_state

    from .test_train_evaluate import short_config

    new = learner_state_dict(init_learner(short_config().learner, 0))
    enc = new["encoder"]
    old = {**new, "encoder": {**enc, "stage2": {k: v for k, v in enc["stage2"].items() if k != "lift"}}}
    path = tmp_path / "v4.pt"
    torch.save({"format": FORMAT, "version": 4, "kind": "resume", "architecture": "predictive", "learner": old}, path)
    data = load_checkpoint(path, kind="resume")
    assert data["version"] == 6 and data["learner"]["encoder"]["stage2"]["lift"].numel() == 0
    assert load_learner_state(data["learner"]).encoder.stage2.lift.numel() == 0


def test_a_version_5_checkpoint_gets_the_expected_rules_model_at_zero_and_the_no_op_as_its_previous_action(tmp_path):
    """Version 6 added the expected rule's advantage model and the previous action; a version-5 file loads with the
    model at zero and the no-op, as a new run starts, and is otherwise unchanged."""
    from pursuit.learn.checkpoint import FORMAT
    from pursuit.learn.loop import init_learner
    from pursuit.learn.run import learner_state_dict, load_learner_state
    from pursuit.world.eye import NO_OP

    from .test_train_evaluate import short_config

    new = learner_state_dict(init_learner(short_config().learner, 0))
    nac = {k: v for k, v in new["nac"].items() if k not in ("action_model", "action_sq_ema")}
    old = {**{k: v for k, v in new.items() if k != "actions_prev"}, "nac": nac}
    path = tmp_path / "v5.pt"
    torch.save({"format": FORMAT, "version": 5, "kind": "resume", "architecture": "predictive", "learner": old}, path)
    data = load_checkpoint(path, kind="resume")
    assert data["version"] == 6
    loaded = load_learner_state(data["learner"])
    assert loaded.nac.action_model.shape == new["nac"]["action_model"].shape and not loaded.nac.action_model.any()
    assert bool((loaded.actions_prev == NO_OP).all()) and loaded.actions_prev.shape == (1, 2)
    assert torch.equal(loaded.nac.theta, new["nac"]["theta"])


def test_a_stop_signal_inside_the_write_stays_an_interrupt_and_leaves_the_old_file(tmp_path, monkeypatch):
    """A second Ctrl-C raised inside torch.save makes its zip writer fail on closing (RuntimeError "unexpected pos");
    the caller still sees the KeyboardInterrupt (the command's exit status 130), no temporary file is left and the
    previous checkpoint is untouched."""
    import pursuit.learn.checkpoint as checkpoint

    path = tmp_path / "resume.pt"
    save_checkpoint(path, {"x": torch.ones(2)}, kind="resume", architecture="predictive")

    def interrupted_save(data, fh):
        try:
            raise KeyboardInterrupt("second stop signal (SIGINT)")
        finally:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos")

    monkeypatch.setattr(checkpoint.torch, "save", interrupted_save)
    with pytest.raises(KeyboardInterrupt, match="second stop signal"):
        save_checkpoint(path, {"x": torch.zeros(2)}, kind="resume", architecture="predictive")
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["resume.pt"]
    assert torch.equal(load_checkpoint(path, kind="resume")["x"], torch.ones(2))
