"""SB3's own test patterns, run against the action-based algorithms (generated from the registry: every
registered ``PolicyGradientAlgorithm``).

Ported from DLR-RM/stable-baselines3's ``tests/test_spaces.py``, ``test_dict_env.py``, ``test_predict.py``,
``test_deterministic.py`` and ``test_save_load.py`` with every assertion kept; SB3's model lists are replaced by
these classes, and its kwargs by small rollouts and nets (complete episodes for the episodic ones) so that the
module stays fast. Where a test checks only that training runs, it also asserts that the updates happened
(``_n_updates``, counted steps, finite parameters). What these classes cannot do is an explicit ``pytest.skip``
with its reason; tests of another algorithm's own machinery (replay buffers, Q-networks, SAC's entropy
coefficient, DQN's target network, SB3's file helpers) are listed at the end as skips.
"""

import base64
import copy
import inspect
import json
import os
import tempfile
import warnings
import zipfile
from collections import OrderedDict
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from gymnasium.spaces.space import Space
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.envs import (
    BitFlippingEnv,
    FakeImageEnv,
    IdentityEnv,
    IdentityEnvBox,
    SimpleMultiObsEnv,
)
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule, get_device
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecFrameStack, VecNormalize

from sb3_policysearch import ALGORITHMS, load_checkpoint
from sb3_policysearch.common.policy_gradient import PolicyGradientAlgorithm

#: SB3's actor-critic patterns (``MlpPolicy``, ``CnnPolicy``, every space); MOTO is left out: its policy is
#: time-indexed and Box-only, and tests/test_moto.py runs the patterns that apply to it
MODEL_LIST = sorted(
    (cls for cls in ALGORITHMS.values() if issubclass(cls, PolicyGradientAlgorithm) and cls.__name__ != "MOTO"),
    key=lambda c: c.__name__,
)
IDS = [cls.__name__ for cls in MODEL_LIST]
BOX_SPACE_FLOAT64 = spaces.Box(low=-1, high=1, shape=(2,), dtype=np.float64)
BOX_SPACE_FLOAT32 = spaces.Box(low=-1, high=1, shape=(2,), dtype=np.float32)


def episodic(cls):
    """Whether the class collects complete episodes by default (REINFORCE, GPOMDP) rather than n_steps."""
    return inspect.signature(cls).parameters["n_episodes"].default is not None


def fast(cls, n_steps=64, net_arch=(16,), n_episodes=1, **extra):
    """SB3's ``n_steps`` for the n_steps classes (one critic epoch, few CG steps); ``n_episodes`` complete episodes
    per rollout for the episodic ones; small nets."""
    kwargs = {"policy_kwargs": {"net_arch": list(net_arch)}}
    if episodic(cls):
        kwargs["n_episodes"] = n_episodes
    else:
        kwargs.update(n_steps=n_steps, n_critic_updates=1, cg_max_steps=5)
    policy_kwargs = {**kwargs.pop("policy_kwargs"), **extra.pop("policy_kwargs", {})}
    return {**kwargs, "policy_kwargs": policy_kwargs, **extra}


def assert_trained(model, total):
    """The updates happened: steps counted, one update per rollout, parameters finite."""
    assert model.num_timesteps >= total
    assert model._n_updates >= 1
    assert all(bool(th.isfinite(p).all()) for p in model.policy.parameters())


# ============================================================================================ test_spaces.py
@dataclass
class DummyEnv(gym.Env):
    observation_space: Space
    action_space: Space

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            super().reset(seed=seed)
        return self.observation_space.sample(), {}


class DummyMultidimensionalAction(DummyEnv):
    def __init__(self):
        super().__init__(BOX_SPACE_FLOAT32, spaces.Box(low=-1, high=1, shape=(2, 2), dtype=np.float32))


class DummyMultiBinary(DummyEnv):
    def __init__(self, n):
        super().__init__(spaces.MultiBinary(n), BOX_SPACE_FLOAT32)


class DummyMultiDiscreteSpace(DummyEnv):
    def __init__(self, nvec):
        super().__init__(spaces.MultiDiscrete(nvec), BOX_SPACE_FLOAT32)


@pytest.mark.parametrize(
    "env",
    [DummyMultiDiscreteSpace([4, 3]), DummyMultiBinary(8), DummyMultiBinary((3, 2)), DummyMultidimensionalAction()],
)
def test_env(env):
    # Check the env used for testing
    check_env(env, skip_render_check=True)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("env", [DummyMultiDiscreteSpace([4, 3]), DummyMultiBinary(8), DummyMultiBinary((3, 2))])
def test_identity_spaces(model_class, env):
    """SB3 runs this for SAC/TD3/DQN: MultiDiscrete and MultiBinary observations (SB3: 500 steps, episodes of
    100; here 32 and 16)."""
    env = gym.wrappers.TimeLimit(copy.deepcopy(env), max_episode_steps=16)
    model = model_class("MlpPolicy", env, gamma=0.5, seed=1, **fast(model_class, n_steps=16, net_arch=[64]))
    model.learn(total_timesteps=32)
    assert_trained(model, 32)
    evaluate_policy(model, env, n_eval_episodes=5, warn=False)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("env", ["Pendulum-v1", "CartPole-v1", DummyMultidimensionalAction()])
def test_action_spaces(model_class, env):
    # every action space is supported (SB3: A2C and PPO)
    kwargs = fast(model_class) if isinstance(env, DummyMultidimensionalAction) else {"n_steps": 64}
    if isinstance(env, DummyMultidimensionalAction):
        env = gym.wrappers.TimeLimit(DummyMultidimensionalAction(), 32)
    kwargs = {k: v for k, v in kwargs.items() if k in inspect.signature(model_class).parameters}
    model = model_class("MlpPolicy", env, **kwargs)
    if not isinstance(env, str):
        model.learn(64)
        assert_trained(model, 64)
        assert model.predict(env.observation_space.sample())[0].shape == (2, 2)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_sde_multi_dim(model_class):
    """SB3 runs this for SAC (with use_sde_at_warmup, a SAC option)."""
    if "use_sde" not in inspect.signature(model_class).parameters:
        pytest.skip(f"{model_class.__name__} has no gSDE (no use_sde parameter): it samples plain Gaussian actions")
    model = model_class(
        "MlpPolicy", DummyMultidimensionalAction(), use_sde=True, sde_sample_freq=2, **fast(model_class, 8)
    )
    model.learn(20)
    assert_trained(model, 20)


def _make_env_safe(env_id, **kwargs):
    try:
        return make_vec_env(env_id, **kwargs)
    except gym.error.DeprecatedEnv:
        # as of gymnasium 1.3.0 Taxi-v3 is deprecated
        fallback_map = {"Taxi-v3": "Taxi-v4"}
        if env_id in fallback_map:
            return make_vec_env(fallback_map[env_id], **kwargs)
        raise


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("env", ["Taxi-v3"])
def test_discrete_obs_space(model_class, env):
    env = _make_env_safe(env, n_envs=2, seed=0)
    kwargs = fast(model_class, n_steps=128)
    if episodic(model_class):
        kwargs["n_episodes"] = 2
    model = model_class("MlpPolicy", env, **kwargs).learn(256)
    assert_trained(model, 256)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize(
    "obs_space",
    [
        BOX_SPACE_FLOAT32,
        BOX_SPACE_FLOAT64,
        spaces.Dict({"a": BOX_SPACE_FLOAT32, "b": BOX_SPACE_FLOAT32}),
        spaces.Dict({"a": BOX_SPACE_FLOAT32, "b": BOX_SPACE_FLOAT64}),
    ],
)
@pytest.mark.parametrize("action_space", [BOX_SPACE_FLOAT32, BOX_SPACE_FLOAT64])
def test_float64_action_space(model_class, obs_space, action_space):
    # SB3: TimeLimit 200, n_steps 64, learn(64); 16 here, one episode or rollout
    env = gym.wrappers.TimeLimit(DummyEnv(obs_space, action_space), max_episode_steps=16)
    policy = "MultiInputPolicy" if isinstance(env.observation_space, spaces.Dict) else "MlpPolicy"
    model = model_class(policy, env, **fast(model_class, n_steps=16, net_arch=[12]))
    model.learn(16)
    initial_obs, _ = env.reset()
    action, _ = model.predict(initial_obs, deterministic=False)
    assert action.dtype == env.action_space.dtype


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_multidim_binary_not_supported(model_class):
    env = DummyEnv(BOX_SPACE_FLOAT32, spaces.MultiBinary([2, 3]))
    with pytest.raises(AssertionError, match=r"Multi-dimensional MultiBinary\(.*\) action space is not supported"):
        model_class("MlpPolicy", env)


# ========================================================================================== test_dict_env.py
class DummyDictEnv(gym.Env):
    """Custom Environment for testing purposes only"""

    metadata = {"render_modes": ["human"]}

    def __init__(self, use_discrete_actions=False, channel_last=False, nested_dict_obs=False, vec_only=False):
        super().__init__()
        if use_discrete_actions:
            self.action_space = spaces.Discrete(3)
        else:
            self.action_space = spaces.Box(low=-1, high=1, shape=(2,), dtype=np.float32)
        n_channels, height, width = 1, 36, 36
        obs_shape = (height, width, n_channels) if channel_last else (n_channels, height, width)
        self.observation_space = spaces.Dict(
            {
                "img": spaces.Box(low=0, high=255, shape=obs_shape, dtype=np.uint8),
                "vec": spaces.Box(low=-1, high=1, shape=(2,), dtype=np.float32),
                "discrete": spaces.Discrete(4),
            }
        )
        # For checking consistency with normal MlpPolicy
        if vec_only:
            self.observation_space = spaces.Dict({"vec": spaces.Box(low=-1, high=1, shape=(2,), dtype=np.float32)})
        if nested_dict_obs:
            # Add dictionary observation inside observation space
            self.observation_space.spaces["nested-dict"] = spaces.Dict({"nested-dict-discrete": spaces.Discrete(4)})

    def seed(self, seed=None):
        if seed is not None:
            self.observation_space.seed(seed)

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.observation_space.seed(seed)
        return self.observation_space.sample(), {}

    def render(self):
        pass


def dict_kwargs(model_class, net_arch=16, cnn_output_dim=16, n_steps=16):
    return fast(
        model_class,
        n_steps=n_steps,
        net_arch=[net_arch],
        policy_kwargs={"features_extractor_kwargs": {"cnn_output_dim": cnn_output_dim}},
    )


@pytest.mark.parametrize("use_discrete_actions", [True, False])
@pytest.mark.parametrize("channel_last", [True, False])
@pytest.mark.parametrize("nested_dict_obs", [True, False])
@pytest.mark.parametrize("vec_only", [True, False])
def test_dict_env(use_discrete_actions, channel_last, nested_dict_obs, vec_only):
    # Check the env used for testing (SB3's test_dict_env.py::test_env)
    if nested_dict_obs:
        with pytest.warns(UserWarning, match=r"Nested observation spaces are not supported"):
            check_env(DummyDictEnv(use_discrete_actions, channel_last, nested_dict_obs, vec_only))
    else:
        check_env(DummyDictEnv(use_discrete_actions, channel_last, nested_dict_obs, vec_only))


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_policy_hint(model_class, policy):
    # Common mistake: using the wrong policy
    with pytest.raises(ValueError):
        model_class(policy, BitFlippingEnv(n_bits=4))


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_goal_env(model_class):
    env = BitFlippingEnv(n_bits=4)
    model = model_class("MultiInputPolicy", env, **fast(model_class, n_steps=32, n_episodes=8)).learn(64)  # SB3: 250
    assert_trained(model, 64)
    evaluate_policy(model, model.get_env())


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_consistency(model_class):
    """
    Make sure that dict obs with vector only vs using flatten obs is equivalent.
    This ensures notable that the network architectures are the same.
    """
    dict_env = DummyDictEnv(use_discrete_actions=False, vec_only=True)
    dict_env.seed(10)
    dict_env = gym.wrappers.TimeLimit(dict_env, 64)  # SB3: 100; one episode per rollout here
    env = gym.wrappers.FlattenObservation(dict_env)
    obs, _ = dict_env.reset()
    n_steps = 128
    kwargs = fast(model_class, net_arch=[8, 8])
    dict_model = model_class("MultiInputPolicy", dict_env, gamma=0.5, seed=1, **kwargs)
    action_before_learning_1, _ = dict_model.predict(obs, deterministic=True)
    dict_model.learn(total_timesteps=n_steps)

    normal_model = model_class("MlpPolicy", env, gamma=0.5, seed=1, **kwargs)
    action_before_learning_2, _ = normal_model.predict(obs["vec"], deterministic=True)
    normal_model.learn(total_timesteps=n_steps)

    action_1, _ = dict_model.predict(obs, deterministic=True)
    action_2, _ = normal_model.predict(obs["vec"], deterministic=True)

    assert np.allclose(action_before_learning_1, action_before_learning_2)
    assert np.allclose(action_1, action_2)
    assert_trained(dict_model, n_steps)  # (added)
    assert_trained(normal_model, n_steps)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("channel_last", [False, True])
def test_dict_spaces(model_class, channel_last):
    """Mixed observations: an image, a vector and a Discrete entry."""
    env = DummyDictEnv(use_discrete_actions=True, channel_last=channel_last)
    env = gym.wrappers.TimeLimit(env, 16)  # SB3: 100 and 128 steps
    model = model_class("MultiInputPolicy", env, gamma=0.5, seed=1, **dict_kwargs(model_class))
    model.learn(total_timesteps=16)
    assert_trained(model, 16)
    evaluate_policy(model, env, n_eval_episodes=5, warn=False)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_multiprocessing(model_class):
    def make_env():
        env = DummyDictEnv(use_discrete_actions=True, channel_last=False)
        return gym.wrappers.TimeLimit(env, 16)  # SB3: 50 and 128 steps

    # fork: the workers need not import torch again (SB3's default start method is forkserver)
    env = make_vec_env(make_env, n_envs=2, vec_env_cls=SubprocVecEnv, vec_env_kwargs={"start_method": "fork"})
    try:
        model = model_class("MultiInputPolicy", env, gamma=0.5, seed=1, **dict_kwargs(model_class))
        model.learn(total_timesteps=32)
        assert_trained(model, 32)
    finally:
        env.close()


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("channel_last", [False, True])
def test_dict_vec_framestack(model_class, channel_last):
    channels_order = {"vec": None, "img": "last" if channel_last else "first"}
    # SB3: n_steps 64, 128 steps, SimpleMultiObsEnv's episodes (at its goal or after 100 steps); here 16 steps
    env = DummyVecEnv(
        [
            lambda: gym.wrappers.TimeLimit(
                SimpleMultiObsEnv(random_start=True, discrete_actions=True, channel_last=channel_last), 16
            )
        ]
    )
    env = VecFrameStack(env, n_stack=3, channels_order=channels_order)
    model = model_class("MultiInputPolicy", env, gamma=0.5, seed=1, **dict_kwargs(model_class, 8, 8))
    model.learn(total_timesteps=16)
    assert_trained(model, 16)
    evaluate_policy(model, env, n_eval_episodes=5, warn=False)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_vec_normalize(model_class):
    env = DummyVecEnv([lambda: gym.wrappers.TimeLimit(DummyDictEnv(use_discrete_actions=False), 16)])  # SB3: 100
    env = VecNormalize(env, norm_obs_keys=["vec"])
    model = model_class("MultiInputPolicy", env, gamma=0.5, seed=1, **dict_kwargs(model_class))
    model.learn(total_timesteps=16)  # SB3: 128
    assert_trained(model, 16)
    evaluate_policy(model, env, n_eval_episodes=5, warn=False)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_dict_nested(model_class):
    """
    Make sure we throw an appropriate error with nested Dict observation spaces
    """
    # Test without manual wrapping to vec-env
    env = DummyDictEnv(nested_dict_obs=True)
    with pytest.raises(NotImplementedError):
        _ = model_class("MultiInputPolicy", env, seed=1)
    # Test with manual vec-env wrapping
    with pytest.raises(NotImplementedError):
        env = DummyVecEnv([lambda: DummyDictEnv(nested_dict_obs=True)])


def test_vec_normalize_image():
    env = VecNormalize(DummyVecEnv([lambda: DummyDictEnv()]), norm_obs_keys=["img"])
    assert env.observation_space.spaces["img"].dtype == np.float32
    assert (env.observation_space.spaces["img"].low == -env.clip_obs).all()
    assert (env.observation_space.spaces["img"].high == env.clip_obs).all()


# =========================================================================================== test_predict.py
class SubClassedBox(spaces.Box):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)


class CustomSubClassedSpaceEnv(gym.Env):
    def __init__(self):
        super().__init__()
        self.observation_space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)
        self.action_space = SubClassedBox(-1, 1, shape=(2,), dtype=np.float32)

    def reset(self, seed=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, self.np_random.random() > 0.5, False, {}


@pytest.mark.parametrize("env_cls", [CustomSubClassedSpaceEnv])
def test_predict_env(env_cls):
    # Check the env used for testing (SB3's test_predict.py::test_env)
    check_env(env_cls(), skip_render_check=True)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("env_id", ["Pendulum-v1", "CartPole-v1"])
def test_auto_wrap(model_class, env_id):
    """Test auto wrapping of env into a VecEnv."""
    env = gym.make(env_id)
    model = model_class("MlpPolicy", env, **fast(model_class))
    model.learn(100)
    assert_trained(model, 100)


# SB3's test_predict runs over the whole registry in tests/test_sb3_patterns.py


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_predict_discrete_observation(model_class):
    """SB3's test_dqn_epsilon_greedy without DQN's exploration_rate: predicting from a Discrete observation (is
    it vectorized?) should not crash."""
    env = IdentityEnv(2)
    model = model_class("MlpPolicy", env)
    obs, _ = env.reset()
    action, _ = model.predict(obs, deterministic=False)
    assert env.action_space.contains(action)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_subclassed_space_env(model_class):
    env = CustomSubClassedSpaceEnv()
    model = model_class("MlpPolicy", env, **fast(model_class, n_steps=32, net_arch=[32], n_episodes=16))
    model.learn(64)  # SB3: 300
    assert_trained(model, 64)
    obs, _ = env.reset()
    env.step(model.predict(obs))


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_mixing_gym_vecenv_api(model_class):
    env = gym.make("CartPole-v1")
    model = model_class("MlpPolicy", env)
    # Reset return a tuple (obs, info)
    wrong_obs = env.reset()
    with pytest.raises(ValueError, match=r"mixing Gym API"):
        model.predict(wrong_obs)


# ===================================================================================== test_deterministic.py
N_STEPS_TRAINING = 100  # SB3: 500 (and Pendulum's episodes of 200 steps, 50 here)
SEED = 0


@pytest.mark.parametrize("algo", MODEL_LIST, ids=IDS)
def test_deterministic_training_common(algo):
    results = [[], []]
    rewards = [[], []]
    # Smaller network
    kwargs = fast(algo, net_arch=[64])
    for i in range(2):
        env = make_vec_env("Pendulum-v1", n_envs=1, env_kwargs={"max_episode_steps": 50})
        model = algo("MlpPolicy", env, seed=SEED, **kwargs)
        model.learn(N_STEPS_TRAINING)
        env = model.get_env()
        obs = env.reset()
        for _ in range(100):
            action, _ = model.predict(obs, deterministic=False)
            obs, reward, _, _ = env.step(action)
            results[i].append(action)
            rewards[i].append(reward)
    assert sum(results[0]) == sum(results[1]), results
    assert sum(rewards[0]) == sum(rewards[1]), rewards


# ======================================================================================= test_save_load.py
def select_env(model_class):
    """IdentityEnvBox(-10, 10) as SB3; episodes of 32 steps (SB3: 100), so that one complete episode is one n_steps=32
    rollout and the step counts of test_set_env (SB3: multiples of 64, here of 32) hold for the episodic classes."""
    return IdentityEnvBox(-10, 10, ep_length=32)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_save_load(tmp_path, model_class):
    """
    Test if 'save' and 'load' saves and loads model correctly
    and if 'get_parameters' and 'set_parameters' and work correctly.
    """
    env = DummyVecEnv([lambda: select_env(model_class)])
    model = model_class("MlpPolicy", env, verbose=1, learning_rate=1e-3, **fast(model_class))
    model.learn(total_timesteps=64)  # SB3: 128 (and below)

    env.reset()
    observations = np.concatenate([env.step([env.action_space.sample()])[0] for _ in range(10)], axis=0)

    # deepcopy to avoid referencing to tensors we are about to modify
    original_params = copy.deepcopy(model.get_parameters())

    # Test that invalid object names throw errors
    invalid_object_params = copy.deepcopy(original_params)
    invalid_object_params["I_should_not_be_a_valid_object"] = "and_I_am_an_invalid_tensor"
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=True)
    with pytest.raises(ValueError):
        model.set_parameters(invalid_object_params, exact_match=False)

    # Test that exact_match catches when something was missed.
    missing_object_params = dict(list(original_params.items())[:-1])
    with pytest.raises(ValueError):
        model.set_parameters(missing_object_params, exact_match=True)

    # Test that exact_match catches when something inside state-dict is missing but we have exact_match.
    missing_state_dict_tensor_params = {}
    for object_name in original_params:
        object_params = {}
        missing_state_dict_tensor_params[object_name] = object_params
        # Skip last item in state-dict
        for k, v in list(original_params[object_name].items())[:-1]:
            object_params[k] = v
    with pytest.raises(RuntimeError):
        # PyTorch load_state_dict throws RuntimeError if strict but invalid state-dict.
        model.set_parameters(missing_state_dict_tensor_params, exact_match=True)

    # Test that parameters do indeed change.
    random_params = {}
    for object_name, params in original_params.items():
        # Do not randomize optimizer parameters (custom layout)
        if "optim" in object_name:
            random_params[object_name] = params
        else:
            # Again, skip the last item in state-dict
            random_params[object_name] = OrderedDict(
                (param_name, th.rand_like(param)) for param_name, param in list(params.items())[:-1]
            )

    # Update model parameters with the new random values
    model.set_parameters(random_params, exact_match=False)

    new_params = model.get_parameters()
    # Check that all params except the final item in each state-dict are different.
    for object_name in original_params:
        # Skip optimizers (no valid comparison with just th.allclose)
        if "optim" in object_name:
            continue
        last_key = list(original_params[object_name].keys())[-1]
        for k in original_params[object_name]:
            if k == last_key:
                # Should be same as before
                assert th.allclose(original_params[object_name][k], new_params[object_name][k]), (
                    "Parameter changed despite not included in the loaded parameters."
                )
            else:
                # Should be different
                assert not th.allclose(original_params[object_name][k], new_params[object_name][k]), (
                    "Parameters did not change as expected."
                )

    params = new_params

    # get selected actions
    selected_actions, _ = model.predict(observations, deterministic=True)

    # Check
    model.save(tmp_path / "test_save.zip")
    del model

    # Check if the model loads as expected for every possible choice of device:
    for device in ["auto", "cpu", "cuda"]:
        model = model_class.load(str(tmp_path / "test_save.zip"), env=env, device=device)

        # check if the model was loaded to the correct device
        assert model.device.type == get_device(device).type
        assert model.policy.device.type == get_device(device).type

        # check if params are still the same after load
        new_params = model.get_parameters()

        # Check that all params are the same as before save load procedure now
        for object_name in new_params:
            # Skip optimizers (no valid comparison with just th.allclose)
            if "optim" in object_name:
                continue
            for key in params[object_name]:
                assert new_params[object_name][key].device.type == get_device(device).type
                assert th.allclose(params[object_name][key].to("cpu"), new_params[object_name][key].to("cpu")), (
                    "Model parameters not the same after save and load."
                )

        # check if model still selects the same actions
        new_selected_actions, _ = model.predict(observations, deterministic=True)
        assert np.allclose(selected_actions, new_selected_actions, 1e-4)

        # check if learn still works
        model.learn(total_timesteps=64)
        assert_trained(model, 64)

        del model

    # Check that loading after compiling works, see GH#2137
    model = model_class.load(tmp_path / "test_save.zip")
    model.policy = th.compile(model.policy)
    model.save(tmp_path / "test_save.zip")
    model_class.load(tmp_path / "test_save.zip")

    # clear file from os
    os.remove(tmp_path / "test_save.zip")


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_set_env(tmp_path, model_class):
    """
    Test if set_env function does work correct
    """
    env = DummyVecEnv([lambda: select_env(model_class)])
    env2 = DummyVecEnv([lambda: select_env(model_class)])
    env3 = select_env(model_class)
    env4 = DummyVecEnv([lambda: select_env(model_class) for _ in range(2)])

    model = model_class("MlpPolicy", env, **fast(model_class, n_steps=32))
    model.learn(total_timesteps=32)

    # change env
    model.set_env(env2, force_reset=True)
    # Check that last obs was discarded
    assert model._last_obs is None
    # learn again
    model.learn(total_timesteps=32, reset_num_timesteps=True)
    assert model.num_timesteps == 32

    # change env test wrapping
    model.set_env(env3)
    # learn again
    model.learn(total_timesteps=32)

    # num_env must be the same
    with pytest.raises(AssertionError):
        model.set_env(env4)

    # Keep the same env, disable reset
    model.set_env(model.get_env(), force_reset=False)
    assert model._last_obs is not None
    # learn again
    model.learn(total_timesteps=32, reset_num_timesteps=False)
    assert model.num_timesteps == 2 * 32

    current_env = model.get_env()
    model.save(tmp_path / "test_save.zip")
    del model
    # Check that we can keep the number of timesteps after loading
    # Here the env kept its state so we don't have to reset
    model = model_class.load(tmp_path / "test_save.zip", env=current_env, force_reset=False)
    assert model._last_obs is not None
    model.learn(total_timesteps=32, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * 32

    del model
    # We are changing the env, the env must reset but we should keep the number of timesteps
    model = model_class.load(tmp_path / "test_save.zip", env=env3, force_reset=True)
    assert model._last_obs is None
    model.learn(total_timesteps=32, reset_num_timesteps=False)
    assert model.num_timesteps == 3 * 32

    del model
    # Load the model with a different number of environments
    model = model_class.load(tmp_path / "test_save.zip", env=env4)
    model.learn(total_timesteps=32)

    # Clear saved file
    os.remove(tmp_path / "test_save.zip")


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_exclude_include_saved_params(tmp_path, model_class):
    """
    Test if exclude and include parameters of save() work
    """
    env = DummyVecEnv([lambda: select_env(model_class)])
    # create model, set verbose as 2, which is not standard
    model = model_class("MlpPolicy", env, policy_kwargs=dict(net_arch=[16]), verbose=2)

    # Check if exclude works
    model.save(tmp_path / "test_save", exclude=["verbose"])
    del model
    model = model_class.load(str(tmp_path / "test_save.zip"))
    # check if verbose was not saved
    assert model.verbose != 2

    # set verbose as something different then standard settings
    model.verbose = 2
    # Check if include works
    model.save(tmp_path / "test_save", exclude=["verbose"], include=["verbose"])
    del model
    # Load with custom objects
    custom_objects = dict(learning_rate=2e-5, dummy=1.0)
    model = model_class.load(str(tmp_path / "test_save.zip"), custom_objects=custom_objects, print_system_info=True)
    assert model.verbose == 2
    # Check that the custom object was taken into account
    assert model.learning_rate == custom_objects["learning_rate"]
    # Check that only parameters that are here already are replaced
    assert not hasattr(model, "dummy")

    # clear file from os
    os.remove(tmp_path / "test_save.zip")


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_save_load_env_cnn(tmp_path, model_class):
    """
    Test loading with an env that requires a ``CnnPolicy``.
    This is to test wrapping and observation space check.
    """
    env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=False)
    kwargs = fast(model_class, n_steps=16, net_arch=[32])  # FakeImageEnv: episodes of 10 steps
    model = model_class("CnnPolicy", env, **kwargs).learn(16)  # SB3: 100 (and below)
    model.save(tmp_path / "test_save")
    # Test loading with env and continuing training
    model = model_class.load(str(tmp_path / "test_save.zip"), env=env, **kwargs).learn(16)
    assert_trained(model, 16)
    # clear file from os
    os.remove(tmp_path / "test_save.zip")

    # Check we can load models saved with SB3 < 1.7.0 (SB3 checks A2C; these share its ActorCriticPolicy)
    del model.policy.pi_features_extractor
    model.save(tmp_path / "test_save")
    with pytest.warns(UserWarning):
        model_class.load(str(tmp_path / "test_save.zip"), env=env, **kwargs).learn(16)
    os.remove(tmp_path / "test_save.zip")


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("policy_str", ["MlpPolicy", "CnnPolicy"])
@pytest.mark.parametrize("use_sde", [False, True])
def test_save_load_policy(tmp_path, model_class, policy_str, use_sde):
    """
    Test saving and loading policy only.
    """
    kwargs = fast(model_class, n_steps=16, learning_rate=1e-3)
    # gSDE is only applicable where the class takes use_sde
    if use_sde and "use_sde" not in inspect.signature(model_class).parameters:
        pytest.skip(f"{model_class.__name__} has no gSDE (no use_sde parameter)")
    if policy_str == "MlpPolicy":
        env = select_env(model_class)
    else:
        env = FakeImageEnv(screen_height=40, screen_width=40, n_channels=2, discrete=False)
    if use_sde:
        kwargs["use_sde"] = True

    env = DummyVecEnv([lambda: env])

    # create model
    model = model_class(policy_str, env, verbose=1, **kwargs)
    model.learn(total_timesteps=16)  # SB3: 128

    env.reset()
    observations = np.concatenate([env.step([env.action_space.sample()])[0] for _ in range(10)], axis=0)

    policy = model.policy
    policy_class = policy.__class__

    # Get dictionary of current parameters
    params = copy.deepcopy(policy.state_dict())

    # Modify all parameters to be random values
    random_params = {param_name: th.rand_like(param) for param_name, param in params.items()}

    # Update model parameters with the new random values
    policy.load_state_dict(random_params)

    new_params = policy.state_dict()
    # Check that all params are different now
    for k in params:
        assert not th.allclose(params[k], new_params[k]), "Parameters did not change as expected."

    params = new_params

    # get selected actions
    selected_actions, _ = policy.predict(observations, deterministic=True)

    # Save and load policy
    policy.save(tmp_path / "policy.pkl")
    del policy

    policy = policy_class.load(tmp_path / "policy.pkl")

    # check if params are still the same after load
    new_params = policy.state_dict()

    # Check that all params are the same as before save load procedure now
    for key in params:
        assert th.allclose(params[key], new_params[key]), "Policy parameters not the same after save and load."

    # check if model still selects the same actions
    new_selected_actions, _ = policy.predict(observations, deterministic=True)
    assert np.allclose(selected_actions, new_selected_actions, 1e-4)

    # clear file from os
    os.remove(tmp_path / "policy.pkl")


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_load_invalid_object(tmp_path, model_class):
    # See GH Issue #1122 for an example of invalid object loading
    path = str(tmp_path / "model_pendulum.zip")
    model_class("MlpPolicy", "Pendulum-v1", learning_rate=lambda _: 1.0).save(path)

    with zipfile.ZipFile(path, mode="r") as archive:
        json_data = json.loads(archive.read("data").decode())
        entries = {info.filename: archive.read(info.filename) for info in archive.infolist()}

    # Intentionally corrupt the data
    serialization = json_data["learning_rate"][":serialized:"]
    base64_object = base64.b64decode(serialization.encode())
    new_bytes = base64_object.replace(b"CodeType", b"CodeTyps")
    json_data["learning_rate"][":serialized:"] = base64.b64encode(new_bytes).decode()
    entries["data"] = json.dumps(json_data, indent=4).encode()
    # Replace with the corrupted file (SB3 calls the zip command line; zipfile here)
    with zipfile.ZipFile(path, mode="w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    with pytest.warns(UserWarning, match=r"custom_objects"):
        model_class.load(path)
    # Load with custom object, no warnings
    with warnings.catch_warnings(record=True) as record:
        model_class.load(path, custom_objects=dict(learning_rate=lambda _: 1.0))
    assert len(record) == 0


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.filterwarnings("error")  # Turn warnings into errors
def test_no_resource_warning(tmp_path, model_class):
    # Check behavior of save/load, see https://github.com/DLR-RM/stable-baselines3/issues/1751
    # check that files are properly closed
    model_class("MlpPolicy", "CartPole-v1", device="cpu").save(tmp_path / "model_cartpole")
    model_class.load(tmp_path / "model_cartpole", device="cpu")

    model_class("MlpPolicy", "CartPole-v1", device="cpu").save(str(tmp_path / "model_cartpole"))
    model_class.load(str(tmp_path / "model_cartpole"), device="cpu")

    # Do the same but in memory, should not close the file
    with tempfile.TemporaryFile() as fp:
        model_class("MlpPolicy", "CartPole-v1", device="cpu").save(fp)
        fp.seek(0)  # (added: SB3's PPO.load rewinds the file itself; the written zip ends at the file's end)
        model_class.load(fp, device="cpu")
        assert not fp.closed
    # (SB3's replay-buffer part: these classes have none)


def step_size_schedules(model_class):
    """The schedulable step sizes of a class beside learning_rate, as (constructor argument, schedule attribute)."""
    return [(name, f"{name}_schedule") for name in model_class.schedulable if name != "learning_rate"]


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_every_schedulable_step_size_follows_its_schedule(model_class):
    """(Not in SB3; its pattern for clip_range.) Each hyperparameter a class lists in ``schedulable`` is a
    constructor argument, takes an SB3 LinearSchedule, and each update logs its value at that update's progress."""
    assert "learning_rate" in model_class.schedulable
    parameters = inspect.signature(model_class).parameters
    schedules = {name: LinearSchedule(0.02, 0.002, 1.0) for name in model_class.schedulable}
    assert set(schedules) <= set(parameters)
    env = make_vec_env("Pendulum-v1", n_envs=1, env_kwargs={"max_episode_steps": 16})
    model = model_class("MlpPolicy", env, **schedules, **fast(model_class, n_steps=16, net_arch=[8]))
    logged = []
    original = model.train

    def train():
        progress = model._current_progress_remaining
        original()
        logged.append((progress, dict(model.logger.name_to_value)))

    model.train = train
    model.learn(48)
    assert len(logged) == 3
    for progress, values in logged:
        for name, schedule in schedules.items():
            assert values[f"train/{name}"] == FloatSchedule(schedule)(progress)


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_cast_lr_schedule(tmp_path, model_class):
    # See GH#1900; the KL bounds of TRPO and NAC too
    schedules = {arg: (lambda t: t * np.sin(1.0) * 0.01) for arg, _ in step_size_schedules(model_class)}
    model = model_class("MlpPolicy", "Pendulum-v1", learning_rate=lambda t: t * np.sin(1.0), **schedules)
    # Note: for recent version of numpy, np.float64 is a subclass of float, so we need to use type here
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))
    for _, attr in step_size_schedules(model_class):
        assert type(getattr(model, attr)(1.0)) is float
        assert np.allclose(getattr(model, attr)(0.5), 0.005 * np.sin(1.0))
    model.save(tmp_path / "model.zip")
    model = model_class.load(tmp_path / "model.zip")
    assert type(model.lr_schedule(1.0)) is float
    assert np.allclose(model.lr_schedule(0.5), 0.5 * np.sin(1.0))
    for _, attr in step_size_schedules(model_class):
        assert type(getattr(model, attr)(1.0)) is float
        assert np.allclose(getattr(model, attr)(0.5), 0.005 * np.sin(1.0))


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_save_load_net_arch_none(tmp_path, model_class):
    """
    Test that the model is loaded correctly when net_arch is manually set to None.
    See GH#1928
    """
    model_class("MlpPolicy", "CartPole-v1", policy_kwargs=dict(net_arch=None)).save(tmp_path / "model.zip")
    model = model_class.load(tmp_path / "model.zip")
    # None has been replaced by the default net arch
    assert model.policy.net_arch is not None
    os.remove(tmp_path / "model.zip")


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_save_load_backward_compatible(tmp_path, model_class):
    """
    Test that lambdas are working when saving/loading models (SB3: PPO's learning_rate and clip_range; here the
    learning rate and the KL bound of TRPO and NAC).
    See GH#2115
    """
    env = DummyVecEnv([lambda: IdentityEnvBox(-1, 1, ep_length=64)])
    schedules = {arg: (lambda _: 0.3) for arg, _ in step_size_schedules(model_class)}
    model = model_class("MlpPolicy", env, learning_rate=lambda _: 0.001, **schedules, **fast(model_class))
    model.learn(total_timesteps=100)

    model.save(tmp_path / "test_schedule_safe.zip")

    model = model_class.load(tmp_path / "test_schedule_safe.zip", env=env)

    assert model.learning_rate(0) == 0.001
    assert model.learning_rate.__name__ == "<lambda>"
    for _, attr in step_size_schedules(model_class):
        assert isinstance(getattr(model, attr), FloatSchedule)
        assert getattr(model, attr).value_schedule(0) == 0.3


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
def test_save_load_clip_range_portable(tmp_path, model_class):
    """
    Test that models using callable schedule classes (e.g., ConstantSchedule, LinearSchedule)
    are saved and loaded correctly without segfaults across different machines.
    This ensures that we don't serialize fragile lambda closures. See GH#2115
    (SB3 checks PPO's clip_range; here the KL bounds of TRPO and NAC)
    """
    if not step_size_schedules(model_class):
        pytest.skip(f"{model_class.__name__} has no step size beside learning_rate (a plain float, as SB3's)")
    env = DummyVecEnv([lambda: IdentityEnvBox(-1, 1, ep_length=64)])
    model = model_class("MlpPolicy", env, **fast(model_class))
    model.learn(total_timesteps=64)
    default = {
        name: inspect.signature(model_class).parameters[name].default for name, _ in step_size_schedules(model_class)
    }

    def check(model):
        # Make sure that classes are used not lambdas by default
        for arg, attr in step_size_schedules(model_class):
            assert isinstance(getattr(model, attr), FloatSchedule)
            assert isinstance(getattr(model, attr).value_schedule, ConstantSchedule)
            assert getattr(model, attr).value_schedule.val == default[arg]

    check(model)
    model.save(tmp_path / "test_schedule_safe.zip")
    # Check that the model is loaded correctly (by SB3's load, and pickle-free)
    check(model_class.load(tmp_path / "test_schedule_safe.zip", env=env))
    check(load_checkpoint(tmp_path / "test_schedule_safe.zip", env=env))


@pytest.mark.parametrize("model_class", MODEL_LIST, ids=IDS)
@pytest.mark.parametrize("loader", ["load", "load_checkpoint"])
def test_save_load_continues_exactly(tmp_path, model_class, loader):
    """(Not in SB3.) Training that is saved, loaded (SB3's load, or the pickle-free one) and continued ends with
    the parameters, counted steps and update count of the same run without the interruption: the checkpoint
    holds the whole training state (optimizer moments, counters, the last observations, the slots' episode
    clocks). Loading re-seeds the env with the model's seed, as SB3's load does (its _setup_model calls
    set_random_seed), so the uninterrupted run is re-seeded at the same point."""

    def start():
        env = make_vec_env("Pendulum-v1", n_envs=1, seed=0, env_kwargs={"max_episode_steps": 24})
        model = model_class("MlpPolicy", env, seed=0, **fast(model_class, n_steps=16, n_episodes=2, net_arch=[8]))
        return model.learn(48)

    straight = start()
    straight.set_random_seed(straight.seed)
    th.manual_seed(123)
    straight.learn(48, reset_num_timesteps=False)

    interrupted = start()
    interrupted.save(tmp_path / "m.zip")
    env = interrupted.get_env()
    if loader == "load":
        resumed = model_class.load(tmp_path / "m.zip", env=env, force_reset=False)
    else:
        resumed = load_checkpoint(tmp_path / "m.zip", env=env, force_reset=False)
    th.manual_seed(123)
    resumed.learn(48, reset_num_timesteps=False)

    assert resumed.num_timesteps == straight.num_timesteps >= interrupted.num_timesteps + 48
    assert resumed._n_updates == straight._n_updates > interrupted._n_updates
    for a, b in zip(straight.policy.parameters(), resumed.policy.parameters(), strict=True):
        assert th.equal(a, b)


@pytest.mark.parametrize(
    "sb3_test",
    [
        "test_save_load.py::test_save_load_pytorch_var (SAC's entropy coefficient)",
        "test_save_load.py::test_save_load_replay_buffer (off-policy replay buffers)",
        "test_save_load.py::test_warn_buffer (off-policy replay buffers)",
        "test_save_load.py::test_save_load_q_net (DQN's Q-network)",
        "test_save_load.py::test_dqn_target_update_interval (DQN's target network)",
        "test_save_load.py::test_save_load_no_target_params (DQN's target network)",
        "test_save_load.py::test_open_file_str_pathlib, test_open_file (SB3's save_util, no algorithm)",
    ],
)
def test_not_applicable(sb3_test):
    pytest.skip(f"SB3's {sb3_test} tests machinery these on-policy algorithms do not have")
