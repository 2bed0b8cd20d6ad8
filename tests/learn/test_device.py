"""train.device: the learner on the CPU or on CUDA; the CUDA path runs only where torch sees a GPU."""

import pytest
import torch

from pursuit.config import ConfigError, apply_overrides
from pursuit.learn.loop import init_learner, learner_step, resolve_device, to_device
from pursuit.learn.run_config import RunConfig

HAS_CUDA = torch.cuda.is_available()


def test_auto_picks_what_is_there_and_cuda_without_a_gpu_is_a_clear_error():
    assert resolve_device("auto").type == ("cuda" if HAS_CUDA else "cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    if not HAS_CUDA:
        with pytest.raises(ConfigError, match="torch sees no CUDA device"):
            resolve_device("cuda")
    with pytest.raises(ConfigError, match="train.device"):
        apply_overrides(RunConfig(), ['train.device="tpu"'])


def _step(cfg, learner, device):
    g = torch.Generator().manual_seed(0)
    windows, proprio = torch.rand(2, 2, 55, 55, generator=g), torch.randn(2, 16, generator=g)
    return learner_step(cfg.learner, learner, windows, proprio, torch.tensor([True, False]))


def test_to_device_keeps_values_and_layouts():
    cfg = RunConfig()
    learner = init_learner(cfg.learner, [0, 1])
    moved = to_device(learner, "cpu")
    bases, moved_bases = learner.encoder.stage2.gassom.bases, moved.encoder.stage2.gassom.bases
    assert torch.equal(bases, moved_bases) and bases.stride() == moved_bases.stride()
    assert moved.policy_gens == learner.policy_gens  # the action streams stay where they are


@pytest.mark.skipif(not HAS_CUDA, reason="needs a CUDA device")
def test_learner_on_cuda_matches_the_cpu_closely():
    cfg = RunConfig()
    cpu = init_learner(cfg.learner, [0, 1])
    gpu = to_device(init_learner(cfg.learner, [0, 1]), "cuda")
    for _ in range(3):
        d_cpu, cpu = _step(cfg, cpu, "cpu")
        d_gpu, gpu = _step(cfg, gpu, "cuda")
    assert gpu.nac.theta.device.type == "cuda"
    assert torch.allclose(d_cpu.probs, d_gpu.probs.cpu(), atol=1e-4)
