"""The config files shipped in configs/ load, validate, and say what the docs say they are."""

from pathlib import Path

import pytest

from pursuit.learn.run_config import resolve_config

CONFIGS = sorted((Path(__file__).parents[2] / "configs").glob("*.toml"))


def _shipped(name: str) -> str:
    return str(next(p for p in CONFIGS if p.name == name))


def test_there_are_shipped_configs():
    assert CONFIGS, "configs/ holds no .toml file"


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_a_shipped_config_resolves(path):
    resolve_config(str(path), [])  # raises ConfigError on an unknown key or a value out of range


def test_the_dark_student_config_is_the_measured_runs_settings():
    # docs/controller.md, "The policy for the dark as a passive student": the runs were trained with these --set
    measured = resolve_config(None, [
        "seed=0", "train.iterations=100000", "train.eval_every_it=20000", 'world.render.hand_texture="dead_leaves"',
        "learner.controller.visual_dropout=0.5", "learner.controller.actor_average_half_life=5000",
        "learner.controller.dark_policy_step=0.003"])
    shipped = resolve_config(_shipped("dark_student.toml"), [])
    assert shipped == measured
    assert shipped != resolve_config(None, [])  # not the defaults


def test_the_held_entropy_config_is_the_measured_runs_settings():
    # docs/controller.md, "The constant entropy bonus again": runs/ent02 and runs/ent02b were trained with
    # configs/dark_student.toml and these --set
    measured = resolve_config(_shipped("dark_student.toml"), [
        "learner.encoder.stage2.pca_dim=256", "learner.controller.entropy_half_life=0",
        "learner.controller.entropy_bonus=0.02"])
    assert resolve_config(_shipped("held_entropy.toml"), []) == measured


def test_the_one_step_critic_config_is_the_measured_runs_settings():
    # docs/controller.md, "The critic's discount ξ = 0 on five seeds": runs/xi36/xi0* were trained with
    # configs/held_entropy.toml and this --set
    measured = resolve_config(_shipped("held_entropy.toml"), ["learner.controller.discount=0"])
    assert resolve_config(_shipped("one_step_critic.toml"), []) == measured
