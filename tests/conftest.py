"""Fixtures for every test folder."""

import json
from pathlib import Path

import pytest
import torch

from pursuit.learn.checkpoint import load_checkpoint
from pursuit.learn.run import TIMING_KEYS
from pursuit.world.scene import World, WorldConfig
from pursuit.world.schedule import ScheduleConfig
from pursuit.world.textures import TextureConfig

# The files that hold most of the suite's time, longest first (measured with --durations=0; docs/speed.md, "The
# suite's order"). With the README's `--dist loadfile --no-loadscope-reorder` the two workers take whole files in
# collection order, so these start first and the many short files fill in behind them: no long file starts last
# while the other worker idles. A file not named keeps its place after them.
LONGEST_FIRST = (
    "learn/test_train_evaluate.py", "experiments/test_study.py", "learn/test_run_safety.py",
    "learn/test_evaluation.py", "experiments/test_study_stop.py", "core/test_bench.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    tests = Path(__file__).parent

    def place(item) -> int:
        path = item.path
        return rank.get(path.relative_to(tests).as_posix(), len(rank)) if path.is_relative_to(tests) else len(rank)

    items.sort(key=place)  # stable: each file's tests keep their order, and the files not named theirs


@pytest.fixture
def one_thread():
    """torch on one thread for the test, restored after it (folders that share the machine with training runs)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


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


def _tensors(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _tensors(v, f"{prefix}{k}.")
        elif isinstance(v, torch.Tensor):
            yield prefix + k, v


@pytest.fixture
def learner_diff():
    """``learner_diff(a, b, kind="evaluation")``: the names of the learner tensors that differ between two
    checkpoint files (bit for bit), or that only one holds; [] when they hold the same learner."""
    def diff(a, b, kind: str = "evaluation") -> list[str]:
        ta, tb = (dict(_tensors(load_checkpoint(p, kind=kind)["learner"])) for p in (a, b))
        return sorted((ta.keys() ^ tb.keys()) | {k for k in ta.keys() & tb.keys() if not torch.equal(ta[k], tb[k])})

    return diff


@pytest.fixture
def run_metrics():
    """``run_metrics(run_dir)``: the run's metrics rows without the timings, which measure the machine, not the
    run; two runs that learnt the same give equal lists."""
    def rows(run_dir) -> list[dict]:
        lines = (Path(run_dir) / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(x).items() if k not in TIMING_KEYS} for x in lines]

    return rows


# ------------------------------------------------- the real scene, shared by tests/world/scene and tests/env
def small_config(**schedule) -> WorldConfig:
    """The real scene with a short curriculum and two procedural textures (fast to generate)."""
    sched = ScheduleConfig(**{"session_it": 20, "reset_it": 10, **schedule})
    return WorldConfig(schedule=sched, textures=TextureConfig(source="dead_leaves", n_dead_leaves=2))


@pytest.fixture(scope="session")
def shared_world():
    w = World(small_config(), seed=0)
    yield w
    w.close()


@pytest.fixture
def world(shared_world):
    """The session's world (slow to build), handed to each test as it was: whatever a test leaves behind, a test
    mode or a changed state, even when it fails, is undone before the next one."""
    saved = shared_world.state()
    yield shared_world
    if shared_world.scripted_arm is not None:
        shared_world.end_test()
    shared_world.load_state(saved)


@pytest.fixture
def make_small_config():
    return small_config
