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
