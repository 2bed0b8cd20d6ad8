"""Command-line errors are clear and name what is wrong."""

import json

import pytest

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
    assert main(["train", "--out", str(tmp_path / "r"), "--branch-at", "10"]) == 2
    assert "--branch-at needs --branch-from" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "r"), "--branch-from", str(tmp_path), "--seeds", "0,1"]) == 2
    assert "change it with --set" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "r"), "--branch-from", str(tmp_path)]) == 2
    assert "holds no config.toml" in capsys.readouterr().err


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
    branch = tmp_path / "branch"
    assert main(["train", "--out", str(branch), "--branch-from", str(tmp_path / "seed3"), "--branch-at", "10",
                 "--set", "learner.controller.actor_step_half_life=5", "--quiet"]) == 0
    assert sorted(p.name for p in (branch / "checkpoints").glob("eval_*")) == ["eval_0000010.pt", "eval_0000020.pt"]
    assert "seed = 3" in (branch / "config.toml").read_text()


def test_every_command_has_an_example_that_parses_and_the_help_is_plain_text(capsys):
    import shlex

    from pursuit.cli import EXAMPLES, build_parser

    parser = build_parser()
    for name, example in EXAMPLES.items():
        args = parser.parse_args(shlex.split(example.split("|")[0])[1:])
        assert args.command == name, example
    with pytest.raises(SystemExit):
        parser.parse_args(["--help"])
    text = capsys.readouterr().out
    assert "``" not in text and all(e in text for e in EXAMPLES.values())


def test_render_previews_a_setting_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "views"
    assert main(["render", "--out", str(out), "--backend", "mujoco", "--poses", "0", "--json",
                 "--set", "world.render.hand_texture=dead_leaves"]) == 0
    assert json.loads(capsys.readouterr().out)["mujoco"]["home"]["fine_55"] > 0.8
    assert (out / "home_mujoco_fine.png").exists()
    assert main(["render", "--out", str(out), "--backend", "pybullet", "--set",
                 "world.render.hand_texture=dead_leaves"]) == 2  # a clear error: the texture needs MuJoCo
