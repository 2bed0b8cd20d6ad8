import pytest

from pursuit.world.scene import World, WorldConfig
from pursuit.world.schedule import ScheduleConfig
from pursuit.world.textures import TextureConfig


def small_config(**schedule) -> WorldConfig:
    """The real scene with a short curriculum and two procedural textures (fast to generate)."""
    sched = ScheduleConfig(**{"session_it": 20, "reset_it": 10, **schedule})
    return WorldConfig(schedule=sched, textures=TextureConfig(source="dead_leaves", n_dead_leaves=2))


@pytest.fixture(scope="session")
def world():
    w = World(small_config(), seed=0)
    yield w
    w.close()


@pytest.fixture
def make_small_config():
    return small_config
