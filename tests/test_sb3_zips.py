"""Zips written by SB3's own algorithms load pickle-free (issue 12, section 2): rebuilt from the plain JSON and the
readable fields of SB3's ``data`` entry and the weights, predicting bit-equal to SB3's own (unpickling) ``load``;
what has no exact readable form is refused with an error that names it."""

from __future__ import annotations

import base64
import json
import pickle
import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C, DQN, PPO, SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import FlattenExtractor

from sb3_policysearch import load_checkpoint
from sb3_policysearch.common.checkpoint import UnsafeCheckpointError
from tests.helpers import Payload as _Payload
from tests.helpers import rewrite as _rewrite

CASES = {
    "ppo": (PPO, "Pendulum-v1", {"n_steps": 64, "batch_size": 32, "n_epochs": 2}),
    "a2c": (A2C, "CartPole-v1", {"n_steps": 8}),
    "sac": (SAC, "Pendulum-v1", {"learning_starts": 16, "batch_size": 16, "buffer_size": 500}),
    "td3": (TD3, "Pendulum-v1", {"learning_starts": 16, "batch_size": 16, "buffer_size": 500}),
    "dqn": (DQN, "CartPole-v1", {"learning_starts": 16, "batch_size": 16, "buffer_size": 500, "train_freq": 4}),
}


def _flat(model) -> th.Tensor:
    return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().clone()


def _observations(model, n: int = 16) -> np.ndarray:
    space = model.observation_space
    space.seed(1)
    return np.stack([space.sample() for _ in range(n)])


def _same_predictions(ours, reference, obs) -> None:
    for deterministic in (True, False):
        th.manual_seed(3)
        mine = ours.predict(obs, deterministic=deterministic)[0]
        th.manual_seed(3)
        theirs = reference.predict(obs, deterministic=deterministic)[0]
        np.testing.assert_array_equal(mine, theirs)  # bit-equal, stochastic actions included


@pytest.mark.parametrize("name", sorted(CASES))
def test_sb3_zip_loads_pickle_free_and_predicts_as_sb3_load(name, tmp_path):
    cls, env_id, kwargs = CASES[name]
    model = cls("MlpPolicy", make_vec_env(env_id, n_envs=1, seed=0), seed=0, **kwargs).learn(64)
    model.save(tmp_path / "model.zip")
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        assert "sb3_policysearch.json" not in archive.namelist()  # written by SB3 alone

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # train_freq / _last_obs are reset (training-only)
        ours = load_checkpoint(tmp_path / "model.zip", algo=name)  # a name, as the command lines pass it
    reference = cls.load(tmp_path / "model.zip")
    assert type(ours) is cls and ours.num_timesteps == reference.num_timesteps
    th.testing.assert_close(_flat(ours), _flat(reference), rtol=0, atol=0)
    _same_predictions(ours, reference, _observations(reference))

    # training continues from the loaded model (optimizer states restored from the .pth entries)
    ours.set_env(make_vec_env(env_id, n_envs=1, seed=1))
    before = _flat(ours)
    ours.learn(64, reset_num_timesteps=False)
    assert ours.num_timesteps == reference.num_timesteps + 64
    assert not th.equal(_flat(ours), before)


def test_no_pickled_value_is_ever_unpickled(tmp_path):
    """Every ``:serialized:`` blob of a SAC zip replaced by a payload: SB3's load runs it, load_checkpoint reads
    only the readable fields beside it and predicts as the honest model."""
    model = SAC("MlpPolicy", "Pendulum-v1", seed=0, learning_starts=8, batch_size=8, buffer_size=100).learn(16)
    model.save(tmp_path / "honest.zip")
    marker = tmp_path / "pwned"
    with zipfile.ZipFile(tmp_path / "honest.zip") as archive:
        data = json.loads(archive.read("data"))
    payload = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    for value in data.values():
        if isinstance(value, dict) and ":serialized:" in value:
            value[":serialized:"] = payload
    _rewrite(tmp_path / "honest.zip", tmp_path / "crafted.zip", {"data": json.dumps(data).encode()})

    with pytest.raises(Exception):  # noqa: B017  (whatever fails after the payload ran)
        SAC.load(tmp_path / "crafted.zip")
    assert marker.exists(), "SB3's load unpickles the data entry"
    marker.unlink()

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ours = load_checkpoint(tmp_path / "crafted.zip", algo=SAC)
    assert not marker.exists()
    _same_predictions(ours, SAC.load(tmp_path / "honest.zip"), _observations(model))


class _DictEnv(gym.Env):
    """Observations ``{"pos", "goal"}`` (for SB3's MultiInputPolicy)."""

    observation_space = spaces.Dict({"pos": spaces.Box(-1, 1, (2,)), "goal": spaces.Box(-1, 1, (2,))})
    action_space = spaces.Box(-1, 1, (2,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), 0.0, False, self.t >= 8, {}


def test_multi_input_policy_loads_with_the_env_that_has_its_dict_space(tmp_path):
    model = PPO("MultiInputPolicy", _DictEnv(), n_steps=16, batch_size=16, n_epochs=1, seed=0)
    model.save(tmp_path / "dict.zip")
    # a Dict space is stored as one printed string: not rebuilt from it, but recognised in an env
    with pytest.raises(UnsafeCheckpointError, match=r"'observation_space'.*Dict.*pass env="):
        load_checkpoint(tmp_path / "dict.zip", algo=PPO)
    ours = load_checkpoint(tmp_path / "dict.zip", algo=PPO, env=_DictEnv())
    reference = PPO.load(tmp_path / "dict.zip")
    obs = {k: np.stack([s.sample() for _ in range(4)]) for k, s in _DictEnv.observation_space.spaces.items()}
    _same_predictions(ours, reference, obs)


def test_inexactly_printed_bounds_need_the_env(tmp_path):
    """SB3 prints float64 bounds with 8 digits: -1.0 could be any of several float64 values, so the space is not
    guessed; an env whose space prints the same is used instead."""

    class Float64Actions(gym.ActionWrapper):
        def __init__(self, env):
            super().__init__(env)
            self.action_space = spaces.Box(-2.0, 2.0, (1,), np.float64)

        def action(self, action):
            return action.astype(np.float32)

    def float64_actions(env):
        return Float64Actions(env)

    env = float64_actions(gym.make("Pendulum-v1"))
    assert env.action_space.dtype == np.float64
    model = PPO("MlpPolicy", env, n_steps=64, seed=0)
    model.save(tmp_path / "f64.zip")
    with pytest.raises(UnsafeCheckpointError, match=r"'action_space'.*cannot be rebuilt exactly.*float64.*env="):
        load_checkpoint(tmp_path / "f64.zip", algo="ppo")
    ours = load_checkpoint(tmp_path / "f64.zip", algo="ppo", env=float64_actions(gym.make("Pendulum-v1")))
    assert ours.action_space.dtype == np.float64
    _same_predictions(ours, PPO.load(tmp_path / "f64.zip"), _observations(model))


class _MyPolicy(ActorCriticPolicy):
    """A user's policy class: only its pickle can rebuild it."""


class _MyExtractor(FlattenExtractor):
    """A user's features extractor."""


@pytest.mark.parametrize(
    "make, entry",
    [
        (lambda: PPO(_MyPolicy, "Pendulum-v1", n_steps=64), "policy_class"),
        (
            lambda: PPO(
                "MlpPolicy", "Pendulum-v1", n_steps=64, policy_kwargs={"features_extractor_class": _MyExtractor}
            ),
            "policy_kwargs",
        ),
        (
            lambda: PPO("MlpPolicy", "Pendulum-v1", n_steps=64, learning_rate=lambda progress: 3e-4 * progress),
            "learning_rate",
        ),
    ],
)
def test_what_cannot_be_rebuilt_is_refused_by_name(make, entry, tmp_path):
    model = make()
    model.save(tmp_path / "custom.zip")
    with pytest.raises(UnsafeCheckpointError, match=rf"'{entry}'.*custom_objects.*trust_remote_code=True"):
        load_checkpoint(tmp_path / "custom.zip", algo=PPO)
    trusted = load_checkpoint(tmp_path / "custom.zip", algo=PPO, trust_remote_code=True)
    obs = _observations(model, 4)
    np.testing.assert_array_equal(
        trusted.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )
    if entry == "learning_rate":  # the caller may supply what the file stores only pickled
        supplied = load_checkpoint(tmp_path / "custom.zip", algo=PPO, custom_objects={"learning_rate": 3e-4})
        np.testing.assert_array_equal(
            supplied.predict(obs, deterministic=True)[0], trusted.predict(obs, deterministic=True)[0]
        )


def test_torch_classes_in_policy_kwargs_are_rebuilt(tmp_path):
    kwargs = {"net_arch": [16], "activation_fn": th.nn.ReLU, "optimizer_class": th.optim.RMSprop}
    model = A2C("MlpPolicy", "CartPole-v1", n_steps=8, seed=0, policy_kwargs=kwargs).learn(16)
    model.save(tmp_path / "relu.zip")
    ours = load_checkpoint(tmp_path / "relu.zip", algo="a2c")
    assert ours.policy_kwargs == kwargs and isinstance(ours.policy.optimizer, th.optim.RMSprop)
    _same_predictions(ours, A2C.load(tmp_path / "relu.zip"), _observations(model))


def test_sb3_zips_need_the_algorithm_named(tmp_path):
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64).save(tmp_path / "ppo.zip")
    with pytest.raises(UnsafeCheckpointError, match=r"not saved by sb3_policysearch.*pass algo="):
        load_checkpoint(tmp_path / "ppo.zip")
    with pytest.raises(UnsafeCheckpointError, match=r"'policy_class'.*ActorCriticPolicy.*not one of.*SACPolicy"):
        load_checkpoint(tmp_path / "ppo.zip", algo="sac")
    with pytest.raises(ValueError, match=r"unknown algorithm 'tqc'.*ppo"):
        load_checkpoint(tmp_path / "ppo.zip", algo="tqc")
