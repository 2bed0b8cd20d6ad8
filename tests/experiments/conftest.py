"""Experiment tests run single-threaded on tiny shapes: the machine is shared with training runs."""

import pytest


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    """Every test of this folder runs with torch on one thread (tests/conftest.py: one_thread)."""
