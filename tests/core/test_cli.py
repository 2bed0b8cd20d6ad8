"""Command-line errors are clear and name what is wrong."""

from pursuit.cli import main


def test_bad_override_names_key(capsys):
    assert main(["config", "--set", "world.plane.distanse_m=0.5"]) == 2
    err = capsys.readouterr().err
    assert "world.plane.distanse_m" in err and "distance_m" in err


def test_out_of_range_names_range(capsys):
    assert main(["config", "--set", "world.plane.distance_m=9"]) == 2
    assert "world.plane.distance_m = 9" in capsys.readouterr().err


def test_config_list_and_resolved(capsys):
    assert main(["config", "--list"]) == 0
    out = capsys.readouterr().out
    assert "world.plane.distance_m" in out and "learner.controller.actor_step" in out
    assert main(["config", "--set", "world.plane.distance_m=0.5"]) == 0
    assert "distance_m = 0.5" in capsys.readouterr().out


def test_train_needs_a_folder(capsys, tmp_path):
    assert main(["train"]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path)]) == 2
    assert "no evaluation checkpoints" in capsys.readouterr().err


def test_train_seeds_errors_name_the_problem(capsys, tmp_path):
    assert main(["train", "--out", str(tmp_path / "r"), "--seeds", "0,x"]) == 2
    assert "--seeds takes comma-separated integers" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "r"), "--seeds", "0,1", "--seed", "3"]) == 2
    assert "--seed or --seeds" in capsys.readouterr().err
    assert main(["train", "--resume", str(tmp_path)]) == 2
    assert "neither config.toml nor seed<k>" in capsys.readouterr().err


def test_train_seeds_writes_one_folder_per_trial_and_resumes_them(capsys, tmp_path):
    short = ["world.textures.source=\"dead_leaves\"", "world.textures.n_dead_leaves=2", "train.eval_every_it=10",
             "train.resume_every_it=10", "train.log_every_it=10", "train.controller_start_it=5"]
    sets = [x for kv in short for x in ("--set", kv)]
    assert main(["train", "--out", str(tmp_path), "--seeds", "3,4", "--iterations", "20", "--quiet", *sets]) == 0
    assert "seed3" in capsys.readouterr().out
    for k in (3, 4):
        assert (tmp_path / f"seed{k}" / "checkpoints" / "eval_0000020.pt").exists()
        assert f"seed = {k}" in (tmp_path / f"seed{k}" / "config.toml").read_text()
    assert main(["train", "--resume", str(tmp_path), "--quiet"]) == 0  # finished: nothing left to train
