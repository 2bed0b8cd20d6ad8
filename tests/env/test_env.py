"""Gymnasium contract of PursuitEnv."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from pursuit.env.pursuit_env import PursuitEnv, make_vector_env


@pytest.fixture
def env(world):
    e = PursuitEnv(world.cfg, world=world)
    yield e  # the shared world is closed by its own fixture


def test_check_env(env):
    check_env(env, skip_render_check=True)


def test_spaces_and_dtypes(env):
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert obs["fine"].dtype == np.float32 and obs["proprio"].shape == (16,)
    assert {"target_velocity_deg", "eye_velocity_deg", "gaze_on_palm_m", "session_type"} <= set(info)


def test_episode_is_one_reset_block(env):
    env.reset(seed=2)
    reset_it = env.config.schedule.reset_it
    for i in range(reset_it - 1):
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated and reward <= 0
        assert truncated == (i == reset_it - 2)
    obs, info = env.reset()
    assert info["iteration"] == reset_it and info["reset"]
    assert np.allclose(obs["proprio"][12:], [0, 0, 0, 0])


def test_same_seed_same_observations(env):
    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(0)
        out = [obs["fine"]]
        for _ in range(5):
            out.append(env.step(env.action_space.sample())[0]["fine"])
        return out

    assert all(np.array_equal(a, b) for a, b in zip(rollout(7), rollout(7)))


def test_bad_action_is_a_clear_error(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="two indices"):
        env.step(np.array([11, 0]))


def test_vector_env(make_small_config):
    venv = make_vector_env(2, make_small_config())
    try:
        obs, _ = venv.reset(seed=0)
        assert obs["fine"].shape == (2, 55, 55)
        obs, reward, term, trunc, info = venv.step(venv.action_space.sample())
        assert reward.shape == (2,) and not np.array_equal(obs["fine"][0], obs["fine"][1])
    finally:
        venv.close()


def test_registered_id_bounded_proprio_and_uint8_images(make_small_config):
    import gymnasium as gym

    import pursuit.env  # noqa: F401 - registers the id
    from pursuit.env import ENV_ID

    env = gym.make(ENV_ID, config=make_small_config(), images="uint8")
    try:
        assert env.spec.max_episode_steps == 500
        space = env.observation_space
        assert np.isfinite(space["proprio"].low).all() and np.isfinite(space["proprio"].high).all()
        assert space["fine"].shape == (1, 55, 55) and space["fine"].dtype == np.uint8
        obs, _ = env.reset(seed=3)
        assert space.contains(obs)
        for _ in range(20):
            obs = env.step(env.action_space.sample())[0]
            assert space.contains(obs)
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()
    with pytest.raises(ValueError, match="images must be"):
        PursuitEnv(make_small_config(), images="rgb")


def test_stable_baselines3_ppo_trains_a_cnn_policy_on_the_env(make_small_config):
    """The README's example, shortened: SB3's MultiInputPolicy uses its CNN on the uint8 foveae."""
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN

    env = PursuitEnv(make_small_config(), images="uint8")
    try:
        model = sb3.PPO("MultiInputPolicy", env, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
        extractor = model.policy.features_extractor
        assert isinstance(extractor, CombinedExtractor)
        assert isinstance(extractor.extractors["fine"], NatureCNN)  # an image, not a flattened vector
        model.learn(total_timesteps=256)
        action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
        assert env.action_space.contains(action)
    finally:
        env.close()
