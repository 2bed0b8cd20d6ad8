"""Named random streams: reproducible and independent of creation order."""

import numpy as np

from pursuit.rng import numpy_stream, torch_stream


def test_streams_reproducible_and_distinct():
    a1 = numpy_stream(3, "world.babble").random(5)
    a2 = numpy_stream(3, "world.babble").random(5)
    b = numpy_stream(3, "world.texture").random(5)
    c = numpy_stream(4, "world.babble").random(5)
    assert np.array_equal(a1, a2)
    assert not np.allclose(a1, b) and not np.allclose(a1, c)


def test_torch_stream_reproducible():
    import torch

    x = torch.rand(4, generator=torch_stream(1, "policy.sample"))
    y = torch.rand(4, generator=torch_stream(1, "policy.sample"))
    assert torch.equal(x, y)


def test_a_derived_seed_is_a_valid_root_seed_fixed_by_its_parts():
    from pursuit.rng import derived_seed

    seeds = {derived_seed(seed, it) for seed in range(3) for it in (0, 80_000, 100_000)}
    assert len(seeds) == 9 and all(0 <= s < 2**31 for s in seeds)
    assert derived_seed(1, 80_000) == derived_seed(1, 80_000) != derived_seed(80_000, 1)
