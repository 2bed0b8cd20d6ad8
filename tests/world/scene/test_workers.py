"""World processes: a world in its own process answers as the same world in this one, several start side by side,
and a world that cannot be built is reported with its seed and its error."""

import multiprocessing as mp
from dataclasses import replace

import numpy as np
import pytest

from pursuit.world.scene import World
from pursuit.world.textures import TextureConfig
from pursuit.world.workers import WorldProcess, WorldProcessError, start_world_processes


def _same_step(a, b) -> None:
    assert a.iteration == b.iteration
    for name in ("fine", "coarse", "proprio"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_worlds_started_side_by_side_answer_as_worlds_in_this_process(make_small_config):
    cfg = make_small_config()
    workers = start_world_processes([(cfg, 3), (cfg, 4)])  # both build while we wait for neither
    try:
        workers[0].wait_started()  # a second wait returns at once
        local = World(cfg, seed=3)
        try:
            first = workers[0].observe()
            _same_step(first, local.observe())
            for action in ([1, 9], [5, 5], [10, 0]):
                _same_step(workers[0].step(np.array(action)), local.step(np.array(action)))
        finally:
            local.close()
        assert not np.array_equal(workers[1].observe().fine, first.fine)  # the same iteration of its own seed's world
    finally:
        for worker in workers:
            worker.close()


def test_a_world_that_cannot_be_built_names_its_seed_and_error_and_an_unwaited_one_closes(make_small_config):
    bad = replace(make_small_config(), textures=TextureConfig(source="folder", dir="/nonexistent/pursuit-textures"))
    with pytest.raises(WorldProcessError, match=r"seed 7 failed during start(.|\n)*does not exist"):
        start_world_processes([(make_small_config(), 6), (bad, 7)])
    assert not [p for p in mp.active_children() if p.name in ("world-6", "world-7")]  # the good one closed too
    unwaited = WorldProcess(make_small_config(), 8, wait=False)
    assert not unwaited.in_flight  # starting is not a step in flight
    unwaited.close()  # waits for the start it never asked for, then stops the worker
    assert not unwaited._proc.is_alive()
    starting = WorldProcess(make_small_config(), 9, wait=False)
    try:
        with pytest.raises(WorldProcessError, match=r"recv_step\(\) without send_step\(\) \(seed 9\)"):
            starting.recv_step()  # the start's answer is not taken for a step's
    finally:
        starting.close()
