"""Named random streams derived from one root seed (imported by every layer).

Each concern (``world.babble``, ``world.texture``, ``encoder.init``, ``policy.sample`` ...) gets its own
stream, derived from the root seed and the stream *name* (not the order of creation), so adding a stream
never shifts the others. NumPy ``Generator`` objects drive the world; ``torch.Generator`` objects drive the model.
"""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

# torch is imported where a torch stream is made, not here: the world layer needs only NumPy streams, and a world
# process (pursuit.world.workers) that never imports torch starts about 1.5 s sooner (docs/speed.md, "A world process
# that never imports torch")


def stream_key(name: str) -> list[int]:
    """Stable integer words for a stream name (independent of Python's hash seed)."""
    digest = hashlib.sha256(name.encode()).digest()
    return [int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4)]


def seed_sequence(root_seed: int, name: str) -> np.random.SeedSequence:
    """The ``SeedSequence`` of stream ``name`` under ``root_seed``."""
    if root_seed < 0:
        raise ValueError(f"seed must be >= 0, got {root_seed}")
    return np.random.SeedSequence(entropy=root_seed, spawn_key=tuple(stream_key(name)))


def derived_seed(*parts: int) -> int:
    """A root seed in [0, 2**31) derived from several integers (e.g. a run's seed and the iteration it branches at),
    for a component that takes one root seed and should not share its streams with the seed it came from."""
    return int(np.random.SeedSequence(list(parts)).generate_state(1)[0]) % 2**31


def numpy_stream(root_seed: int, name: str) -> np.random.Generator:
    """A NumPy generator for stream ``name``."""
    return np.random.Generator(np.random.PCG64(seed_sequence(root_seed, name)))


def torch_stream(root_seed: int, name: str, device: str | torch.device = "cpu") -> torch.Generator:
    """A torch generator for stream ``name`` on ``device``."""
    import torch

    seed = int(seed_sequence(root_seed, name).generate_state(2, np.uint64)[0] >> np.uint64(1))
    gen = torch.Generator(device=device)
    gen.manual_seed(seed)
    return gen


def numpy_state(gen: np.random.Generator) -> dict:
    """Checkpointable state of a NumPy generator (plain Python containers only)."""
    return gen.bit_generator.state


def set_numpy_state(gen: np.random.Generator, state: dict) -> None:
    gen.bit_generator.state = state
