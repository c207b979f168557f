"""SB3's own test patterns, run against every algorithm of the registry.

Ported from Stable-Baselines3's ``tests/test_spaces.py``, ``test_predict.py``, ``test_callbacks.py``,
``test_logger.py``, ``test_tensorboard.py``, ``test_deterministic.py`` and ``test_cnn.py``: the model lists are
replaced by this package's classes (generated from the registry) and the assertions kept. What a class cannot do
is an explicit skip with its reason.
"""

from __future__ import annotations

import dataclasses
import itertools

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import (
    CallbackList,
    EveryNTimesteps,
    LogEveryNTimesteps,
    StopTrainingOnMaxEpisodes,
)
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import sb3_policysearch as ps

#: every algorithm of the registry but MOTO, whose time-indexed, Box-only policy cannot take ``MlpPolicy`` or
#: categorical spaces: tests/test_moto.py runs the patterns that apply to it (predict, callbacks, logger, seeds)
ALGORITHMS = sorted((name, cls) for name, cls in ps.ALGORITHMS.items() if name != "moto")
NAMES = [name for name, _ in ALGORITHMS]
CLASSES = [cls for _, cls in ALGORITHMS]
#: the episodic classes (the action-based ones run SB3's own test_predict.py and test_spaces.py, ported in
#: tests/test_pg_parity.py, for the patterns marked below)
EPISODIC = [cls for cls in CLASSES if issubclass(cls, ps.EpisodicAlgorithm)]
EPISODIC_NAMES = [name for name, cls in ALGORITHMS if issubclass(cls, ps.EpisodicAlgorithm)]
BOX = spaces.Box(-1.0, 1.0, (2,), np.float32)


def episodic(cls: type) -> bool:
    return issubclass(cls, ps.EpisodicAlgorithm)


def small(cls: type, n_envs: int = 1) -> dict:
    """The smallest budget of each kind: a population of 2 per env slot, or two-episode / 32-step rollouts."""
    kwargs: dict = {"seed": 0, "policy_kwargs": {"net_arch": [8]}}
    if episodic(cls):
        kwargs["population_size"] = 2 * n_envs
    elif "n_episodes" in cls.__init__.__code__.co_varnames:
        kwargs["n_episodes"] = 2
    else:
        kwargs["n_steps"] = 32
    return kwargs


@dataclasses.dataclass
class DummyEnv(gym.Env):
    """SB3's test env: random observations, reward 0 (here: minus the squared first action entry), ``horizon``
    steps per episode (truncated)."""

    observation_space: spaces.Space
    action_space: spaces.Space
    horizon: int = 5

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:  # (SB3's DummyVecEnv resets with seed=None after an episode: keep the stream)
            self.observation_space.seed(seed + 1)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        reward = -float(np.square(np.asarray(action, dtype=np.float64)).reshape(-1)[0])
        return self.observation_space.sample(), reward, False, self.t >= self.horizon, {}


def toy_env(horizon: int = 5) -> DummyEnv:
    """A short-episode Box env (5 steps), where SB3's tests use Pendulum only to have any continuous env."""
    return DummyEnv(spaces.Box(-1.0, 1.0, (3,), np.float32), BOX, horizon=horizon)


def multidimensional_action_env() -> DummyEnv:
    return DummyEnv(BOX, spaces.Box(-1.0, 1.0, (2, 2), np.float32))


OBSERVATION_SPACES = {
    "discrete": spaces.Discrete(10),
    "multidiscrete": spaces.MultiDiscrete([4, 3]),
    "multibinary": spaces.MultiBinary(8),
    "multibinary-2d": spaces.MultiBinary((3, 2)),
    "dict-with-discrete": spaces.Dict({"a": BOX, "b": spaces.Discrete(3)}),
}


# ------------------------------------------------------------------ test_spaces.py
@pytest.mark.parametrize("space", list(OBSERVATION_SPACES), ids=list(OBSERVATION_SPACES))
@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_categorical_observation_spaces(cls, space):
    """SB3's test_identity_spaces / test_discrete_obs_space: learn on Discrete, MultiDiscrete, MultiBinary and Dict
    observations (the policy one-hot encodes them), then predict valid actions."""
    obs_space = OBSERVATION_SPACES[space]
    env = DummyEnv(obs_space, BOX)
    policy = "MultiInputPolicy" if isinstance(obs_space, spaces.Dict) else "MlpPolicy"
    model = cls(policy, env, **small(cls))
    model.learn(40)
    assert model.num_timesteps >= 40
    obs, _ = env.reset(seed=3)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == BOX.shape and BOX.contains(action.astype(np.float32))
    assert all(th.isfinite(p).all() for p in model.policy.parameters())


@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_multidimensional_box_action(cls):
    """SB3's test_action_spaces with DummyMultidimensionalAction: a (2, 2) Box action learns and predicts (2, 2)."""
    env = multidimensional_action_env()
    model = cls("MlpPolicy", env, **small(cls))
    model.learn(64)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2, 2)
    assert env.action_space.contains(action.astype(np.float32))
    vec_obs = np.stack([obs, obs])
    actions, _ = model.predict(vec_obs, deterministic=True)
    assert actions.shape == (2, 2, 2)


# ------------------------------------------------------------------ test_predict.py
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_predict(cls, env_id):
    """SB3's test_predict: one observation gives one action of the action space's shape; a VecEnv batch a batch."""
    model = cls("MlpPolicy", env_id, **small(cls, n_envs=8 if episodic(cls) else 1))
    env = gym.make(env_id)
    vec_env = DummyVecEnv([lambda: gym.make(env_id), lambda: gym.make(env_id)])
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs)
    assert isinstance(action, np.ndarray)
    assert action.shape == env.action_space.shape
    assert env.action_space.contains(action)
    vec_env_obs = vec_env.reset()
    action, _ = model.predict(vec_env_obs)
    assert isinstance(action, np.ndarray)
    assert action.shape[0] == vec_env_obs.shape[0]


@pytest.mark.parametrize("cls", EPISODIC, ids=EPISODIC_NAMES)  # action-based: tests/test_pg_parity.py
def test_auto_wrap(cls):
    """SB3's test_auto_wrap: a Gymnasium env is wrapped into a VecEnv."""
    model = cls("MlpPolicy", gym.make("Pendulum-v1", max_episode_steps=20), **small(cls))
    model.learn(100)
    assert model.get_env().num_envs == 1 and model.num_timesteps >= 100


@pytest.mark.parametrize("cls", EPISODIC, ids=EPISODIC_NAMES)  # action-based: tests/test_pg_parity.py
def test_mixing_gym_vecenv_api(cls):
    """SB3's test_mixing_gym_vecenv_api: ``predict(env.reset())`` (an ``(obs, info)`` tuple) names the mistake."""
    env = gym.make("CartPole-v1")
    model = cls("MlpPolicy", env, **small(cls))
    wrong_obs = env.reset()
    with pytest.raises(ValueError, match=r"mixing Gym API"):
        model.predict(wrong_obs)


# ------------------------------------------------------------------ test_callbacks.py
@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_callbacks(cls, tmp_path):
    """SB3's test_callbacks (the parts without evaluation): LogEveryNTimesteps, EveryNTimesteps and
    StopTrainingOnMaxEpisodes in a CallbackList see the model's locals and counters."""
    model = cls("MlpPolicy", toy_env(), **small(cls))
    model.set_logger(Logger(folder=None, output_formats=[]))
    seen = []

    class Record(EveryNTimesteps):
        def _on_event(self) -> bool:
            seen.append(self.num_timesteps)
            return super()._on_event()

    event_callback = Record(n_steps=128, callback=None)
    log_callback = LogEveryNTimesteps(n_steps=64)
    callback_max_episodes = StopTrainingOnMaxEpisodes(max_episodes=100)
    callback = CallbackList([event_callback, log_callback, callback_max_episodes])
    model.learn(400, callback=callback)
    assert model.env.observation_space.contains(callback.locals["new_obs"][0])
    assert event_callback.locals["new_obs"] is callback.locals["new_obs"]
    # one env: every on_step is one counted transition
    assert event_callback.num_timesteps == model.num_timesteps
    assert event_callback.n_calls == model.num_timesteps
    assert seen and all(b - a >= 128 for a, b in itertools.pairwise(seen))


@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_stop_training_on_max_episodes_counts_every_slot(cls):
    """SB3's test_callbacks, multi-env part: with 2 envs and max_episodes=1, training stops after one episode per
    env (episodic: after two episodes, which a population of 2 on 2 slots plays in one round)."""
    envs = make_vec_env("Pendulum-v1", n_envs=2, seed=0, env_kwargs={"max_episode_steps": 20})
    model = cls("MlpPolicy", envs, **small(cls, n_envs=2))
    callback_max_episodes = StopTrainingOnMaxEpisodes(max_episodes=1)
    model.learn(400, callback=CallbackList([callback_max_episodes]))
    assert callback_max_episodes.n_episodes // 2 == 1
    assert model.num_timesteps // 2 == 20


# ------------------------------------------------------------------ test_logger.py
class InMemoryLogger(Logger):
    """SB3's InMemoryLogger: keeps the last dumped values."""

    def __init__(self) -> None:
        super().__init__(folder=None, output_formats=[])
        self.dumped: dict = {}

    def dump(self, step: int = 0) -> None:
        self.dumped.update(self.name_to_value)
        super().dump(step)


class DummySuccessEnv(gym.Env):
    """SB3's test env: ``info["is_success"]`` at each episode's end from a list of successes."""

    def __init__(self, dummy_successes: list[list[bool]], ep_steps: int):
        self.n_steps = self.log_id = self.ep_id = 0
        self.ep_steps, self.dummy_success = ep_steps, dummy_successes
        self.num_logs, self.ep_per_log = len(dummy_successes), len(dummy_successes[0])
        self.steps_per_log = self.ep_per_log * ep_steps
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.n_steps = 0
        if self.ep_id == self.ep_per_log:
            self.ep_id = 0
            self.log_id = (self.log_id + 1) % self.num_logs
        return 0, {}

    def step(self, action):
        self.n_steps += 1
        truncated = self.n_steps >= self.ep_steps
        info = {}
        if truncated:
            info["is_success"] = self.dummy_success[self.log_id][self.ep_id]
            self.ep_id += 1
        return 0, 0.0, False, truncated, info


@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_rollout_success_rate(cls):
    """SB3's test_rollout_success_rate_onpolicy_algo: ``rollout/success_rate`` is the success ratio of the last
    ``stats_window_size`` episodes (here each learn() call plays exactly one log period of 10 episodes)."""
    successes = [[True] * 3 + [False] * 7, [True] * 5 + [False] * 5, [True] * 8 + [False] * 2]
    ep_steps = 10
    env = Monitor(DummySuccessEnv(successes, ep_steps), info_keywords=("is_success",))
    steps_per_log = env.unwrapped.steps_per_log
    kwargs = small(cls)
    if episodic(cls):
        kwargs["population_size"] = 10
    elif "n_episodes" in kwargs:
        kwargs["n_episodes"] = 10
    else:
        kwargs["n_steps"] = steps_per_log
    model = cls("MlpPolicy", env, stats_window_size=10, **kwargs)
    logger = InMemoryLogger()
    model.set_logger(logger)
    for expected in (0.3, 0.5, 0.8):
        model.learn(total_timesteps=steps_per_log, log_interval=1, reset_num_timesteps=False)
        assert logger.dumped["rollout/success_rate"] == pytest.approx(expected)


class EpisodeEndSuccesses(gym.Wrapper):
    """Notes the env's own ``info["is_success"]`` at each episode's end."""

    def __init__(self, env: gym.Env, seen: list[bool]):
        super().__init__(env)
        self.seen = seen

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            self.seen.append(bool(info["is_success"]))
        return obs, reward, terminated, truncated, info


def _success_task(task: str, seen: list[bool]) -> gym.Env:
    if task.startswith("robosuite/"):
        return EpisodeEndSuccesses(gym.make(task, horizon=4), seen)
    ps.envs.ensure_registered(task)
    env = gym.make(task, max_episode_steps=4)
    env.unwrapped.distance_threshold = 0.1  # so that random reaching succeeds in some episodes, not all
    return EpisodeEndSuccesses(env, seen)


@pytest.mark.parametrize("task", ["FetchReachDense-v4", "robosuite/Lift-Panda-v0"])
@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_rollout_success_rate_on_the_robot_tasks(cls, task):
    """Every algorithm logs ``rollout/success_rate`` from the robot task's own flag: the mean of the flags at
    the last (up to ``stats_window_size``) episode ends."""
    if task.startswith("robosuite/"):
        pytest.importorskip("robosuite")
    seen: list[bool] = []
    env = DummyVecEnv([lambda: Monitor(_success_task(task, seen))])
    kwargs = small(cls)
    if not episodic(cls) and "n_steps" in kwargs:
        kwargs["n_steps"] = 8
    policy = "MultiInputPolicy" if isinstance(env.observation_space, spaces.Dict) else "MlpPolicy"
    model = cls(policy, env, stats_window_size=20, **kwargs)
    logger = InMemoryLogger()
    model.set_logger(logger)
    model.learn(total_timesteps=40, log_interval=1)
    finished = len(model.ep_success_buffer)
    assert finished >= 2 and seen[-finished:] == list(model.ep_success_buffer)
    assert logger.dumped["rollout/success_rate"] == pytest.approx(np.mean(seen[-finished:][-20:]))


FETCH_MANIPULATION = [f"Fetch{t}{r}-v4" for t in ("Push", "Slide", "PickAndPlace") for r in ("", "Dense")]


@pytest.mark.parametrize("task", FETCH_MANIPULATION)
@pytest.mark.parametrize("cls", [ps.CMAES, ps.TRPO], ids=["episodic", "action-based"])
def test_rollout_success_rate_on_fetch_manipulation(cls, task):
    """FetchPush, FetchSlide and FetchPickAndPlace (sparse and dense) build from their ids in either engine,
    and ``rollout/success_rate`` is the mean of their own flags at the episode ends."""
    seen: list[bool] = []

    def make():
        ps.envs.ensure_registered(task)
        env = gym.make(task, max_episode_steps=4)
        env.unwrapped.distance_threshold = 0.2  # some episodes succeed (Push 55%, PickAndPlace 33%, Slide 8%)
        return Monitor(EpisodeEndSuccesses(env, seen))

    kwargs = small(cls)
    if "n_steps" in kwargs:
        kwargs["n_steps"] = 8
    model = cls("MultiInputPolicy", DummyVecEnv([make]), stats_window_size=20, **kwargs)
    logger = InMemoryLogger()
    model.set_logger(logger)
    model.learn(total_timesteps=48, log_interval=1)
    finished = len(model.ep_success_buffer)
    assert finished >= 4 and seen[-finished:] == list(model.ep_success_buffer)
    assert logger.dumped["rollout/success_rate"] == pytest.approx(np.mean(seen[-finished:][-20:]))


# ------------------------------------------------------------------ test_tensorboard.py
@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_tensorboard_run_is_named_after_the_algorithm(cls, tmp_path):
    """SB3's test_tensorboard: the run folder is ``<ClassName>_1`` by default, ``<tb_log_name>_1`` when given."""
    pytest.importorskip("tensorboard")
    model = cls("MlpPolicy", toy_env(), tensorboard_log=str(tmp_path), **small(cls))
    model.learn(10)
    model.learn(10, tb_log_name="custom", reset_num_timesteps=True)
    folders = sorted(p.name for p in tmp_path.iterdir())
    assert folders == sorted([f"{cls.__name__}_1", "custom_1"])


# ------------------------------------------------------------------ test_deterministic.py
@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_deterministic_training(cls):
    """SB3's test_deterministic_training_common: two models with the same seed end with the same parameters and
    the same actions; another seed differs."""
    results = []
    for seed in (3, 3, 4):
        kwargs = {**small(cls, n_envs=2), "seed": seed}
        model = cls("MlpPolicy", make_vec_env(toy_env, n_envs=2, seed=seed), **kwargs)
        model.learn(200)
        obs = np.linspace(-1, 1, 12, dtype=np.float32).reshape(4, 3)
        results.append(
            (th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().numpy(), model.predict(obs)[0])
        )
    np.testing.assert_array_equal(results[0][0], results[1][0])
    np.testing.assert_array_equal(results[0][1], results[1][1])
    assert not np.array_equal(results[0][0], results[2][0])


# ------------------------------------------------------------------ loading without an env
@pytest.mark.parametrize("cls", CLASSES, ids=NAMES)
def test_learn_without_env_names_set_env(cls, tmp_path):
    """A model loaded without an env: ``learn`` names the fix (``set_env``) instead of a bare AssertionError; after
    ``set_env`` it trains."""
    model = cls("MlpPolicy", toy_env(), **small(cls))
    model.save(tmp_path / "m.zip")
    loaded = cls.load(tmp_path / "m.zip")
    with pytest.raises(ValueError, match=r"set_env"):
        loaded.learn(10)
    loaded.set_env(make_vec_env(toy_env, n_envs=1, seed=0))
    loaded.learn(10)
    assert loaded.num_timesteps >= 10


# ------------------------------------------------------------------ test_cnn.py
@pytest.mark.parametrize("cls", EPISODIC, ids=EPISODIC_NAMES)
def test_cnn_policy_on_channel_last_images(cls):
    """SB3's test_cnn: ``CnnPolicy`` on a channel-last image env (SB3 adds ``VecTransposeImage`` itself). The
    NatureCNN actor has over 100k parameters, so the search is diagonal (separable): a generation allocates
    O(population x d), never a d x d matrix (which would be 90 GB here), and ``predict`` takes the raw
    channel-last image."""
    import tracemalloc

    from stable_baselines3.common.envs import FakeImageEnv
    from stable_baselines3.common.vec_env import VecTransposeImage

    if cls is ps.MORE:
        pytest.skip("MORE fits a quadratic model to O(d) samples: not for 100k parameters (docs/algorithms/more.md)")
    env = FakeImageEnv(screen_height=36, screen_width=36, n_channels=3, discrete=False)
    env.ep_length = 3
    model = cls("CnnPolicy", env, population_size=4, seed=0, normalize_obs=False)
    assert isinstance(model.get_env(), VecTransposeImage)
    d = model.actor.dim
    assert d >= 100_000
    tracemalloc.start()
    try:
        model.learn(24)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert model.n_generations >= 2
    assert peak < 64 * 4 * d * 8, f"{peak / 1e6:.0f} MB for d = {d}"
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs)
    assert action.shape == (5,) and env.action_space.contains(action)
