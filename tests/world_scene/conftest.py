import pytest

from pursuit.world.scene import World, WorldConfig
from pursuit.world.schedule import ScheduleConfig
from pursuit.world.textures import TextureConfig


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
