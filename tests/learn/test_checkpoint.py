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
