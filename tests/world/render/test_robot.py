"""Building the trimmed iCub model: cache hits, rebuilds on changed settings or source, clear errors."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from pursuit.config import ConfigError
from pursuit.world.robot import RobotConfig, RobotModelError, build_robot_model, source_urdf


def test_model_is_trimmed_and_cached(robot, model_cache):
    root = ET.parse(robot.urdf_path).getroot()
    links = {e.get("name") for e in root.findall("link")}
    assert {"r_hand", "head", "r_eye", "eyes_tilt_frame"} <= links
    assert len(links) < 40  # pybullet's getLinkState breaks above ~100 links
    assert not root.findall(".//collision")
    assert all(m.get("filename").startswith(str(robot.mesh_dir)) for m in root.iter("mesh"))
    assert 15_000 < robot.n_triangles < 30_000
    stamps = {p: p.stat().st_mtime_ns for p in Path(model_cache).rglob("*") if p.is_file()}
    again = build_robot_model(RobotConfig(cache_dir=str(model_cache)))
    assert again.urdf_path == robot.urdf_path
    assert stamps == {p: p.stat().st_mtime_ns for p in Path(model_cache).rglob("*") if p.is_file()}  # the cache, reused


def test_rebuilds_when_settings_change(robot, model_cache):
    other = build_robot_model(RobotConfig(cache_dir=str(model_cache), decimation=4.0))
    assert other.urdf_path != robot.urdf_path
    assert other.n_triangles < robot.n_triangles


def test_rebuilds_when_source_changes(tmp_path):
    src = source_urdf(RobotConfig())
    text = src.read_text().replace("package://iCub/", str(src.parents[2]) + "/")  # share/iCub/...
    user = tmp_path / "user.urdf"
    user.write_text(text)
    cfg = RobotConfig(urdf_path=str(user), cache_dir=str(tmp_path / "cache"), decimation=10.0)
    first = build_robot_model(cfg)
    user.write_text(text + "\n<!-- edited -->\n")
    second = build_robot_model(cfg)
    assert first.urdf_path != second.urdf_path and second.urdf_path.is_file()


def test_missing_user_urdf_names_the_file(tmp_path):
    missing = tmp_path / "nope" / "full.urdf"
    with pytest.raises(RobotModelError, match="does not exist"):
        build_robot_model(RobotConfig(urdf_path=str(missing), cache_dir=str(tmp_path)))


def test_broken_or_foreign_urdf_gives_clear_errors(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'>")
    with pytest.raises(RobotModelError, match="not valid XML"):
        build_robot_model(RobotConfig(urdf_path=str(bad), cache_dir=str(tmp_path)))
    bad.write_text("<robot name='x'><link name='a'/></robot>")
    with pytest.raises(RobotModelError, match="no link 'r_hand'"):
        build_robot_model(RobotConfig(urdf_path=str(bad), cache_dir=str(tmp_path)))


def test_wrist_outside_joint_limits_is_rejected():
    with pytest.raises(ConfigError, match="r_wrist_prosup"):
        RobotConfig(wrist_deg=(-70.0, 0.0, 0.0))
