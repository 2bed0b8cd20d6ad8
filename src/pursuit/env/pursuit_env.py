"""Env layer: the world behind the Gymnasium API, so that other learners (SB3, CleanRL...) can be plugged in.

An *episode* is one 500-iteration block of the curriculum (a texture, an eye reset). ``step`` returns
``truncated=True`` on the block's last iteration; the next ``reset()`` (without a seed) moves the world into the
next block, which continues the session schedule. ``reset(seed=s)`` restarts the whole curriculum from
iteration 0 with the named random streams of ``s``, so the same seed gives identical observations.

Observation: ``fine`` and ``coarse`` (55, 55) float32 foveae in [0, 1] (or, with ``images="uint8"``, (1, 55, 55)
uint8 in [0, 255]: channel first, as Stable-Baselines3's image policies expect) and ``proprio`` (16,) float32 raw
encoder readings, bounded by :func:`proprio_bounds`. Action: MultiDiscrete([11, 11]), indices of the pan and tilt
eye accelerations (Eq. 7).
Reward: the negative squared error between the target and the actual eye velocity, ground truth offered for
baseline learners. The paper's learner ignores it and computes its own reward from vision (Eq. 11-12).
``info`` carries the ground truth (target velocity, eye velocity, gaze on the palm, session type, iteration).
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pursuit.senses.fovea import FOVEA_PX
from pursuit.senses.proprio import N_PROPRIO
from pursuit.world.eye import N_ACTIONS, NO_OP
from pursuit.world.scene import World, WorldConfig, WorldStep

NO_OP_ACTION = np.array([NO_OP, NO_OP])  # zero acceleration on both axes


ENV_ID = "pursuit/Pursuit-v0"
ImageFormat = Literal["float", "uint8"]


def proprio_bounds(cfg: WorldConfig) -> tuple[np.ndarray, np.ndarray]:
    """(16,) lower and upper bounds of the proprioceptive readings (order of ``PROPRIO_NAMES``).

    Arm angles are in (-180, 180] deg, so their first and second differences are within ±360 and ±720; the eye's
    position is within its limits and its velocity within the velocity limit (``world.eye``). Readings are clipped
    to these bounds, which they cannot exceed for angles in that range.
    """
    eye = cfg.eye
    high = np.concatenate([np.full(4, 180.0), np.full(4, 360.0), np.full(4, 720.0), eye.limits,
                           np.full(2, eye.velocity_limit_deg)]).astype(np.float32)
    return -high, high


def observation_space(cfg: WorldConfig | None = None, images: ImageFormat = "float") -> spaces.Dict:
    """The observation space; ``images`` chooses float (55, 55) in [0, 1] or uint8 (1, 55, 55) foveae."""
    if images == "float":
        window = spaces.Box(0.0, 1.0, (FOVEA_PX, FOVEA_PX), np.float32)
    else:
        window = spaces.Box(0, 255, (1, FOVEA_PX, FOVEA_PX), np.uint8)
    low, high = proprio_bounds(cfg or WorldConfig())
    return spaces.Dict({"fine": window, "coarse": window, "proprio": spaces.Box(low, high, (N_PROPRIO,), np.float32)})


def _window(image: np.ndarray, images: ImageFormat) -> np.ndarray:
    image = np.clip(image, 0.0, 1.0)
    if images == "float":
        return image.astype(np.float32)
    return (image * 255 + 0.5).astype(np.uint8)[None]


def _obs(step: WorldStep, images: ImageFormat, bounds: tuple[np.ndarray, np.ndarray]) -> dict[str, np.ndarray]:
    return {
        "fine": _window(step.fine, images),
        "coarse": _window(step.coarse, images),
        "proprio": np.clip(step.proprio.astype(np.float32), *bounds),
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
        images: ``"float"`` (55, 55) float32 foveae in [0, 1], or ``"uint8"`` (1, 55, 55) for CNN policies.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, config: WorldConfig | None = None, render_mode: str | None = None, world: World | None = None,
                 images: ImageFormat = "float"):
        if images not in ("float", "uint8"):
            raise ValueError(f"images must be 'float' or 'uint8', got {images!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config or WorldConfig()
        self.render_mode, self.images = render_mode, images
        self.observation_space = observation_space(self.config, images)
        self._bounds = proprio_bounds(self.config)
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
        return _obs(step, self.images, self._bounds), _info(step)

    def step(self, action):
        action = np.asarray(action, dtype=np.int64).reshape(2)
        if not self.action_space.contains(action):
            raise ValueError(f"action must be two indices in [0, {N_ACTIONS - 1}] (pan, tilt), got {action!r}")
        step = self.world.step(action)
        error = step.target_velocity_deg - step.eye_velocity_deg
        reset_it = self.config.schedule.reset_it
        truncated = (step.iteration + 1) % reset_it == 0
        return _obs(step, self.images, self._bounds), -float(error @ error), False, truncated, _info(step)

    def render(self):
        if self.render_mode == "rgb_array":
            return self.world.renderer.render_full()
        return None

    def close(self):
        if self._world is not None:
            self._world.close()
            self._world = None


def make_vector_env(num_envs: int, config: WorldConfig | None = None, images: ImageFormat = "float"
                    ) -> gym.vector.SyncVectorEnv:
    """``num_envs`` independent robots behind Gymnasium's vector API (autoreset on the next step)."""
    return gym.vector.SyncVectorEnv([lambda: PursuitEnv(config, images=images) for _ in range(num_envs)])


def register() -> None:
    """Register :data:`ENV_ID` with Gymnasium (done on ``import pursuit.env``); ``gymnasium.make(ENV_ID)`` then
    takes this class's keyword arguments (``config``, ``images``, ``render_mode``). An episode is one reset block
    (``world.schedule.reset_it`` = 500 iterations by default), which the env ends itself with ``truncated``."""
    if ENV_ID not in gym.registry:
        gym.register(ENV_ID, entry_point="pursuit.env.pursuit_env:PursuitEnv",
                     max_episode_steps=WorldConfig().schedule.reset_it)
