"""Configuration validation, round trip and dotted overrides."""

from dataclasses import dataclass, field
from typing import Literal

import pytest

from pursuit.config import (
    ConfigError,
    Validated,
    apply_overrides,
    from_dict,
    load_toml,
    param,
    save_toml,
    to_dict,
)


@dataclass(frozen=True, kw_only=True)
class Inner(Validated):
    distance_m: float = param(0.6, low=0.05, high=5.0, doc="plane distance")
    size: tuple[float, float] = param((1.0, 2.0), low=0.0)
    mode: Literal["a", "b"] = param("a")


@dataclass(frozen=True, kw_only=True)
class Outer(Validated):
    inner: Inner = field(default_factory=Inner)
    n: int = param(3, low=1, high=10)
    name: str = param("x")


def test_round_trip(tmp_path):
    cfg = Outer(inner=Inner(distance_m=0.5, size=(3.0, 4.0), mode="b"), n=7, name="y")
    assert from_dict(Outer, to_dict(cfg)) == cfg
    save_toml(cfg, tmp_path / "c.toml")
    assert load_toml(Outer, tmp_path / "c.toml") == cfg


def test_out_of_range_names_key_and_range():
    with pytest.raises(ConfigError, match=r"inner\.distance_m.*\[0\.05, 5\.0\]"):
        from_dict(Outer, {"inner": {"distance_m": 9.0}})


def test_unknown_key_named():
    with pytest.raises(ConfigError, match=r"unknown setting inner\.distanse_m"):
        from_dict(Outer, {"inner": {"distanse_m": 0.5}})


def test_wrong_type_named():
    with pytest.raises(ConfigError, match=r"n = 'three'.*int"):
        from_dict(Outer, {"n": "three"})
    with pytest.raises(ConfigError, match=r"inner\.mode.*one of 'a', 'b'"):
        from_dict(Outer, {"inner": {"mode": "c"}})
    with pytest.raises(ConfigError, match="n = 2.5"):
        from_dict(Outer, {"n": 2.5})


def test_dotted_overrides():
    cfg = apply_overrides(Outer(), ["inner.distance_m=0.5", "n=4", "inner.size=[2, 3]", "name=abc"])
    assert cfg.inner.distance_m == 0.5 and cfg.n == 4 and cfg.inner.size == (2.0, 3.0) and cfg.name == "abc"
    with pytest.raises(ConfigError, match="unknown setting inner.nope"):
        apply_overrides(Outer(), ["inner.nope=1"])
    with pytest.raises(ConfigError, match="key=value"):
        apply_overrides(Outer(), ["inner.distance_m"])
    with pytest.raises(ConfigError, match="out of range"):
        apply_overrides(Outer(), ["n=0"])


def test_bad_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_toml(Outer, tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("n = [")
    with pytest.raises(ConfigError, match="cannot parse"):
        load_toml(Outer, bad)


@pytest.mark.parametrize("text", ["nan", "inf", "-inf"])
def test_non_finite_numbers_fail_even_where_a_range_would_let_nan_through(text):
    with pytest.raises(ConfigError, match=r"inner.distance_m = .* must be a finite number"):
        apply_overrides(Outer(), [f"inner.distance_m={text}"])
    with pytest.raises(ConfigError, match="inner.size .*finite"):
        apply_overrides(Outer(), [f"inner.size=[1.0, {text}]"])


def test_yaml_reads_scientific_notation_as_floats_and_integers_as_integers(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("n: 4\ninner:\n  distance_m: 5e-1\n  size: [1E0, 2]\n")
    cfg = load_toml(Outer, path)
    assert cfg.n == 4 and cfg.inner.distance_m == 0.5 and cfg.inner.size == (1.0, 2.0)


@pytest.mark.parametrize("name, content, message", [
    ("list.yaml", b"- 1\n- 2\n", "top level must be a table of settings"),
    ("nested.yaml", b"inner: 3\n", "inner must be a table of settings"),
    ("latin1.toml", "n = 3 # caf\u00e9\n".encode("latin-1"), "is not UTF-8 text"),
    ("folder.toml", None, "cannot read config file"),
])
def test_malformed_config_files_are_clear_errors(tmp_path, name, content, message):
    path = tmp_path / name
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=message):
        load_toml(Outer, path)
