"""Env layer: the world behind the Gymnasium API, so that other learners (SB3, CleanRL...) can be plugged in.

An *episode* is one 500-iteration block of the curriculum (a texture, an eye reset). ``step`` returns
``truncated=True`` on the block's last iteration; the next ``reset()`` (without a seed) moves the world into the
next block, which continues the session schedule. ``reset(seed=s)`` restarts the whole curriculum from
iteration 0 with the named random streams of ``s``, so the same seed gives identical observations.

Observation: ``fine`` and ``coarse`` (55, 55) float32 foveae in [0, 1] and ``proprio`` (16,) float32 raw encoder
readings. Action: MultiDiscrete([11, 11]), indices of the pan and tilt eye accelerations (Eq. 7).
Reward: the negative squared error between the target and the actual eye velocity, ground truth offered for
baseline learners. The paper's learner ignores it and computes its own reward from vision (Eq. 11-12).
``info`` carries the ground truth (target velocity, eye velocity, gaze on the palm, session type, iteration).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pursuit.senses.fovea import FOVEA_PX
from pursuit.senses.proprio import N_PROPRIO
from pursuit.world.eye import N_ACTIONS
from pursuit.world.scene import World, WorldConfig, WorldStep

NO_OP_ACTION = np.array([N_ACTIONS // 2, N_ACTIONS // 2])  # index 5 = zero acceleration on both axes


def observation_space() -> spaces.Dict:
    window = spaces.Box(0.0, 1.0, (FOVEA_PX, FOVEA_PX), np.float32)
    return spaces.Dict(
        {"fine": window, "coarse": window, "proprio": spaces.Box(-np.inf, np.inf, (N_PROPRIO,), np.float32)}
    )


def _obs(step: WorldStep) -> dict[str, np.ndarray]:
    return {
        "fine": np.clip(step.fine, 0.0, 1.0).astype(np.float32),
        "coarse": np.clip(step.coarse, 0.0, 1.0).astype(np.float32),
        "proprio": step.proprio.astype(np.float32),
    }


def _info(step: WorldStep) -> dict[str, Any]:
    return {
        "iteration": step.iteration,
        "session_type": step.session_type,
        "reset": step.reset,
        "target_velocity_deg": step.target_velocity_deg.copy(),
        "eye_velocity_deg": step.eye_velocity_deg.copy(),
        "gaze_on_palm_m": step.gaze_on_palm_m.copy(),
    }


class PursuitEnv(gym.Env):
    """The iCub eye-hand scene as a Gymnasium environment (one robot).

    Args:
        config: world settings (default: the paper's).
        render_mode: ``"rgb_array"`` returns the 320x240 right-eye image from :meth:`render`.
        world: an existing :class:`World` to wrap (tests share one renderer this way).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, config: WorldConfig | None = None, render_mode: str | None = None, world: World | None = None):
        self.config = config or WorldConfig()
        self.render_mode = render_mode
        self.observation_space = observation_space()
        self.action_space = spaces.MultiDiscrete([N_ACTIONS, N_ACTIONS])
        self._world = world
        self._started = False

    @property
    def world(self) -> World:
        if self._world is None:
            self._world = World(self.config, seed=0)
        return self._world

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None or not self._started:
            start_seed = seed if seed is not None else int(self.np_random.integers(2**31 - 1))
            self.world.start(start_seed)
            self._started = True
            step = self.world.observe()
        else:
            # the block's last action is a no-op: the next iteration resets the eye anyway
            step = self.world.step(NO_OP_ACTION)
        return _obs(step), _info(step)

    def step(self, action):
        action = np.asarray(action, dtype=np.int64).reshape(2)
        if not self.action_space.contains(action):
            raise ValueError(f"action must be two indices in [0, {N_ACTIONS - 1}] (pan, tilt), got {action!r}")
        step = self.world.step(action)
        error = step.target_velocity_deg - step.eye_velocity_deg
        reset_it = self.config.schedule.reset_it
        truncated = (step.iteration + 1) % reset_it == 0
        return _obs(step), -float(error @ error), False, truncated, _info(step)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.world.renderer.render_full()
        return None

    def close(self):
        if self._world is not None:
            self._world.close()
            self._world = None


def make_vector_env(num_envs: int, config: WorldConfig | None = None) -> gym.vector.SyncVectorEnv:
    """``num_envs`` independent robots behind Gymnasium's vector API (autoreset on the next step)."""
    return gym.vector.SyncVectorEnv([lambda: PursuitEnv(config) for _ in range(num_envs)])
