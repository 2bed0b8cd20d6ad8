"""Fixtures for every test folder."""

import pytest


class Killed(Exception):
    """Raised by :func:`train_killed_at`'s callback: training ends there with no tidying up, as under kill -9."""


@pytest.fixture
def train_killed_at():
    """``train_killed_at(train_fn, *args, at=N, **kw)`` trains until N iterations are done and stops as a killed
    process would (after that iteration's own checkpoints, before anything else)."""
    def run(train_fn, *args, at: int, **kw):
        def kill(report):
            if report.iteration == at:
                raise Killed(at)

        with pytest.raises(Killed):
            train_fn(*args, callback=kill, **kw)

    return run
