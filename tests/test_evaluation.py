"""Population evaluation: only the playing slots step, with the plain path's results (issue 13)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecTransposeImage

from sb3_policysearch import CEM, CMAES, SNES
from sb3_policysearch.common.vec_env import SubsetSubprocVecEnv, reset_slot, subset_stepper


class VariedLengthEnv(gym.Env):
    """Episodes of 1 to 12 steps (drawn at reset); reward 1 + [action > 0] (exact in float32), success when
    the last action was positive. Counts its ``step`` calls."""

    observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.n_steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.length, self.t = int(self.np_random.integers(1, 13)), 0
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action):
        self.n_steps += 1
        self.t += 1
        positive = bool(np.asarray(action)[0] > 0)
        obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        done = self.t >= self.length
        return obs, 1.0 + positive, done, False, {"is_success": positive} if done else {}


class PlainDummyVecEnv(DummyVecEnv):
    """Not ``DummyVecEnv`` exactly: the engine steps every slot (the plain path)."""


def _venv(cls: type = DummyVecEnv, n: int = 3) -> DummyVecEnv:
    return cls([lambda: Monitor(VariedLengthEnv()) for _ in range(n)])


def _executed(venv) -> int:
    return int(sum(venv.get_attr("n_steps")))


def _train(venv, algo: type = CEM, steps: int = 300, **kwargs):
    model = algo("LinearPolicy", venv, seed=3, population_size=6, sigma=0.5, **kwargs)
    model.learn(steps)
    return model


@pytest.mark.parametrize("n_episodes, crn", [(1, False), (3, False), (2, True)])
def test_subset_stepping_executes_exactly_the_counted_steps(n_episodes, crn):
    subset, plain = _venv(), _venv(PlainDummyVecEnv)
    assert subset_stepper(subset) is not None and subset_stepper(plain) is None
    a = _train(subset, n_episodes=n_episodes, common_random_numbers=crn)
    b = _train(plain, n_episodes=n_episodes, common_random_numbers=crn)
    lengths = [ep["l"] for ep in a.ep_info_buffer]
    # every executed step is counted, and every counted step is an episode's
    assert _executed(subset) == a.num_timesteps == sum(lengths)
    if not crn:  # (under common random numbers a round's episodes all have one length: none waits)
        assert _executed(plain) > b.num_timesteps  # idle slots stepped on the plain path
    # the same runs: returns, lengths, steps and parameters
    assert a.num_timesteps == b.num_timesteps and a.n_generations == b.n_generations
    assert [ep["r"] for ep in a.ep_info_buffer] == [ep["r"] for ep in b.ep_info_buffer]
    assert lengths == [ep["l"] for ep in b.ep_info_buffer]
    np.testing.assert_array_equal(a.get_actor_vector(), b.get_actor_vector())
    np.testing.assert_array_equal(a.search.mean, b.search.mean)


def test_monitor_sees_every_played_step_once():
    venv = _venv()
    model = _train(venv, n_episodes=2, common_random_numbers=False)
    monitor_lengths = [n for m in venv.envs for n in m.get_episode_lengths()]
    monitor_returns = [r for m in venv.envs for r in m.get_episode_rewards()]
    played = list(model.ep_info_buffer)
    assert sum(monitor_lengths) == model.num_timesteps == _executed(venv)
    assert sorted(monitor_returns) == sorted(ep["r"] for ep in played)
    assert sorted(monitor_lengths) == sorted(ep["l"] for ep in played)


def test_success_buffer_filled_and_logged():
    class Keys(KVWriter):
        def __init__(self) -> None:
            self.values: dict = {}

        def write(self, key_values, key_excluded, step=0):
            self.values.update(key_values)

    venv = _venv()
    model = CEM("LinearPolicy", venv, seed=0, population_size=6)
    keys = Keys()
    model.set_logger(Logger(folder=None, output_formats=[keys]))
    model.learn(200)
    successes = list(model.ep_success_buffer)
    assert len(successes) == len(model.ep_info_buffer) > 0
    assert 0.0 < np.mean(successes) < 1.0  # (random signs of the actions: both kinds of ends)
    assert keys.values["rollout/success_rate"] == pytest.approx(np.mean(successes))


def test_vec_monitor_falls_back_to_the_plain_path():
    wrapped = VecMonitor(_venv())
    assert subset_stepper(wrapped) is None
    a, b = _train(wrapped), _train(_venv())
    assert [ep["r"] for ep in a.ep_info_buffer] == [ep["r"] for ep in b.ep_info_buffer]
    np.testing.assert_array_equal(a.get_actor_vector(), b.get_actor_vector())


def test_subprocess_subset_vec_env_matches_dummy():
    fns = [lambda: Monitor(VariedLengthEnv()) for _ in range(3)]
    sub = SubsetSubprocVecEnv(fns, start_method="fork")
    try:
        assert subset_stepper(sub) is not None
        a = _train(sub, algo=CMAES, n_episodes=2)
        executed = _executed(sub)
    finally:
        sub.close()
    b = _train(_venv(), algo=CMAES, n_episodes=2)
    assert executed == a.num_timesteps == b.num_timesteps
    assert [ep["r"] for ep in a.ep_info_buffer] == [ep["r"] for ep in b.ep_info_buffer]
    np.testing.assert_array_equal(a.get_actor_vector(), b.get_actor_vector())


class ImageEnv(gym.Env):
    """Channel-last 36 x 36 x 3 images; 4-step episodes; reward = the action."""

    observation_space = spaces.Box(0, 255, (36, 36, 3), np.uint8)
    action_space = spaces.Discrete(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.integers(0, 255, (36, 36, 3), dtype=np.uint8), {}

    def step(self, action):
        self.t += 1
        image = self.np_random.integers(0, 255, (36, 36, 3), dtype=np.uint8)
        return image, float(action), self.t >= 4, False, {}


def test_transpose_image_reset_and_subset_step():
    venv = VecTransposeImage(DummyVecEnv([ImageEnv, ImageEnv]))
    first = reset_slot(venv, 1, seed=7)
    raw, _ = ImageEnv().reset(seed=7)
    assert first.shape == (3, 36, 36)
    np.testing.assert_array_equal(first, np.transpose(raw, (2, 0, 1)))
    # a subset step gives what VecTransposeImage.step gives for those slots
    twin = VecTransposeImage(DummyVecEnv([ImageEnv, ImageEnv]))
    venv.seed(1), twin.seed(1)
    venv.reset(), twin.reset()
    step = subset_stepper(venv)
    assert step is not None
    for _ in range(4):
        obs, rewards, dones, infos = step(np.array([1, 0]), np.array([0, 1]))
        full = twin.step(np.array([1, 0]))
        np.testing.assert_array_equal(obs, full[0])
        np.testing.assert_array_equal(rewards, full[1])
        np.testing.assert_array_equal(dones, full[2])
    assert dones.all() and infos[0]["terminal_observation"].shape == (3, 36, 36)
    np.testing.assert_array_equal(infos[0]["terminal_observation"], full[3][0]["terminal_observation"])


def test_cnn_policy_on_channel_last_images():
    """SB3 wraps the image env in VecTransposeImage itself; the engine accepts it and resets through it."""
    env = DummyVecEnv([ImageEnv, ImageEnv])
    model = SNES("CnnPolicy", env, seed=0, policy_kwargs={"features_extractor_kwargs": {"features_dim": 8}})
    assert isinstance(model.env, VecTransposeImage)
    assert model.actor.dim >= 70_000
    model.learn(40)
    # a generation of candidates, each a 4-step episode, all counted
    assert model.num_timesteps % 4 == 0 and model.num_timesteps >= 40
    assert [ep["l"] for ep in model.ep_info_buffer] == [4] * (model.num_timesteps // 4)
