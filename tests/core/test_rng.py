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
