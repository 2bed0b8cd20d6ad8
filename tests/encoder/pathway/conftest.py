"""Encoder-pathway tests run single-threaded: the shapes are small and the CI machine is shared."""

import pytest


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    """Every test of this folder runs with torch on one thread (tests/conftest.py: one_thread)."""
