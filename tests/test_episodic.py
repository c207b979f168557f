"""The episodic engine: batched forward, exact resume, SB3 behaviour, bad input."""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from torch import nn

from sb3_policysearch import ALGORITHMS, CEM, MORE, PGPE, REPS, EpisodicAlgorithm, LinearPolicy, hub
from sb3_policysearch.episodic.actor import BatchedActor
from tests.envs import PointEnv, TupleObsEnv
from tests.helpers import fetch_env

#: every episodic algorithm of the registry
ALGOS = sorted((c for c in ALGORITHMS.values() if issubclass(c, EpisodicAlgorithm)), key=lambda c: c.__name__)
#: the save/load continuation runs each with common random numbers, and without for those that pool generations
SAVE_LOAD_CASES = [(algo, True) for algo in ALGOS] + [(algo, False) for algo in (CEM, REPS, MORE)]


class LinearExtractor(BaseFeaturesExtractor):
    """A features extractor with parameters: forces the vmap path."""

    def __init__(self, observation_space, features_dim: int = 6):
        super().__init__(observation_space, features_dim)
        self.net = nn.Sequential(nn.Flatten(), nn.Linear(int(np.prod(observation_space.shape)), features_dim), nn.ELU())

    def forward(self, obs):
        return self.net(obs)


FORWARD_CASES = [
    ("LinearPolicy", lambda n: make_vec_env("InvertedPendulum-v5", n_envs=n, seed=0), {}, True),
    (
        "MlpPolicy",
        lambda n: make_vec_env("InvertedPendulum-v5", n_envs=n, seed=0),
        {"net_arch": [16, 8]},
        True,
    ),
    ("MlpPolicy", lambda n: make_vec_env("CartPole-v1", n_envs=n, seed=0), {"net_arch": [8]}, True),
    (
        "MlpPolicy",
        lambda n: make_vec_env("Pendulum-v1", n_envs=n, seed=0),
        {"net_arch": [8], "activation_fn": nn.ReLU},
        True,
    ),
    ("MultiInputPolicy", fetch_env, {"net_arch": [16]}, True),
    ("LinearPolicy", fetch_env, {}, True),
    ("GoalErrorPolicy", fetch_env, {}, True),
    (
        "MlpPolicy",
        lambda n: make_vec_env("InvertedPendulum-v5", n_envs=n, seed=0),
        {"net_arch": [8], "features_extractor_class": LinearExtractor},
        False,
    ),
    (
        "MlpPolicy",
        lambda n: make_vec_env("Pendulum-v1", n_envs=n, seed=0),
        {"net_arch": [8], "activation_fn": nn.GELU},
        False,
    ),
    *(
        (
            "MlpPolicy",
            lambda n: make_vec_env("Pendulum-v1", n_envs=n, seed=0),
            {"net_arch": [8, 8], "activation_fn": activation},
            True,
        )
        for activation in (nn.ELU, nn.LeakyReLU, nn.SiLU, nn.ReLU6)
    ),
]


@pytest.mark.parametrize("policy,make_env,policy_kwargs,fast", FORWARD_CASES)
def test_batched_forward_equals_per_candidate_forward(policy, make_env, policy_kwargs, fast):
    n = 5
    env = make_env(n)
    model = CEM(policy, env, policy_kwargs=policy_kwargs, seed=0, normalize_obs=False)
    batched = model.batched
    assert batched.uses_fast_path == fast
    rng = np.random.default_rng(0)
    thetas = model.get_actor_vector() + rng.standard_normal((n, model.actor.dim))
    batched.set_all(thetas)
    obs = env.reset()
    for _ in range(3):
        actions = batched.act(obs)
        for k in range(n):
            model.set_actor_vector(thetas[k])
            single = {key: v[k : k + 1] for key, v in obs.items()} if isinstance(obs, dict) else obs[k : k + 1]
            expected, _ = model.policy.predict(single, deterministic=True)
            np.testing.assert_allclose(actions[k], expected[0], rtol=1e-5, atol=1e-5)
        obs, *_ = env.step(actions)
    if fast:  # the numpy fast path and the vmap path agree
        slow = BatchedActor(model.actor, n)
        slow.uses_fast_path = False
        slow._vmapped = slow._build_vmap()
        slow.set_all(thetas)
        np.testing.assert_allclose(slow.outputs(obs), batched.outputs(obs), rtol=1e-5, atol=1e-5)


def test_actor_excludes_value_head_and_log_std_and_init_policy_is_copied():
    env = make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0)
    ppo = PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, seed=0)
    model = CEM("MlpPolicy", env, init_policy=ppo, seed=0)
    assert not model.normalize_obs  # the PPO weights expect raw observations
    names = model.actor.names
    assert all("value" not in n and "log_std" not in n for n in names)
    expected_dim = sum(p.numel() for p in ppo.policy.mlp_extractor.policy_net.parameters())
    expected_dim += sum(p.numel() for p in ppo.policy.action_net.parameters())
    assert model.actor.dim == expected_dim
    np.testing.assert_allclose(model.search.mean, model.get_actor_vector())
    obs = env.reset()
    np.testing.assert_allclose(model.predict(obs)[0], ppo.predict(obs, deterministic=True)[0], atol=1e-6)
    model.set_actor_vector(np.zeros(model.actor.dim))  # the PPO model is not touched
    assert np.abs(ppo.predict(obs, deterministic=True)[0]).sum() > 0


@pytest.mark.parametrize("algo,crn", SAVE_LOAD_CASES, ids=[f"{a.__name__}-crn{c}" for a, c in SAVE_LOAD_CASES])
def test_save_load_learn_continues_exactly(algo, crn, tmp_path):
    def make():
        return make_vec_env("InvertedPendulum-v5", n_envs=3, seed=0)

    a = algo("LinearPolicy", make(), seed=1, population_size=8, common_random_numbers=crn)
    a.learn(1500)
    a.save(tmp_path / "model.zip")
    b = algo.load(tmp_path / "model.zip", env=make())
    np.testing.assert_array_equal(a.get_actor_vector(), b.get_actor_vector())
    a.learn(3000, reset_num_timesteps=False)
    b.learn(3000, reset_num_timesteps=False)
    assert a.num_timesteps == b.num_timesteps and a.n_generations == b.n_generations
    np.testing.assert_array_equal(a.get_actor_vector(), b.get_actor_vector())
    np.testing.assert_array_equal(a.search.cov, b.search.cov)
    np.testing.assert_array_equal(a.obs_normalizer.moments[None].mean, b.obs_normalizer.moments[None].mean)
    # and a fresh model with the same seed makes the same run
    c = algo("LinearPolicy", make(), seed=1, population_size=8, common_random_numbers=crn)
    c.learn(1500)
    c.learn(3000, reset_num_timesteps=False)
    np.testing.assert_array_equal(a.get_actor_vector(), c.get_actor_vector())


class StepCounter(BaseCallback):
    def __init__(self):
        super().__init__()
        self.deltas: list[int] = []
        self._last = 0

    def _on_training_start(self):
        self._last = self.model.num_timesteps

    def _on_step(self):
        self.deltas.append(self.model.num_timesteps - self._last)
        self._last = self.model.num_timesteps
        return True


def test_callbacks_fire_per_vecenv_step(tmp_path):
    n_envs = 4
    env = make_vec_env("InvertedPendulum-v5", n_envs=n_envs, seed=0)
    eval_cb = EvalCallback(
        make_vec_env("InvertedPendulum-v5", n_envs=1, seed=1),
        eval_freq=50,
        n_eval_episodes=2,
        log_path=str(tmp_path / "eval"),
        verbose=0,
    )
    ckpt_cb = CheckpointCallback(save_freq=100, save_path=str(tmp_path), name_prefix="cem")
    counter = StepCounter()
    model = CEM("LinearPolicy", env, seed=0, population_size=8, stats_window_size=10_000)
    model.learn(3000, callback=[counter, eval_cb, ckpt_cb])
    n_calls = len(counter.deltas)
    assert eval_cb.n_calls == n_calls == ckpt_cb.n_calls
    assert len(eval_cb.evaluations_timesteps) == n_calls // 50 > 0
    assert len(list(tmp_path.glob("cem_*_steps.zip"))) == n_calls // 100 > 0
    # each VecEnv step adds the number of slots still playing a candidate: between 1 and n_envs
    assert all(1 <= d <= n_envs for d in counter.deltas)
    # num_timesteps counts the transitions of the evaluated episodes, nothing else
    assert model.num_timesteps == sum(ep["l"] for ep in model.ep_info_buffer) == sum(counter.deltas)
    assert len(model.ep_info_buffer) == model.n_generations * model.population_size
    # a checkpoint loads and acts like the model it was taken from
    loaded = CEM.load(sorted(tmp_path.glob("cem_*_steps.zip"))[-1])
    assert loaded.population_size == model.population_size


def test_callback_can_stop_training():
    class StopAt(BaseCallback):
        def _on_step(self):
            return self.n_calls < 7

    model = CEM("LinearPolicy", make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0), seed=0)
    before = model.get_actor_vector()
    model.learn(10_000, callback=StopAt())
    assert model.n_generations == 0 and model.num_timesteps <= 14
    np.testing.assert_array_equal(model.get_actor_vector(), before)


class KeyCollector(KVWriter):
    def __init__(self):
        self.keys: set[str] = set()

    def write(self, key_values, key_excluded, step=0):
        self.keys |= set(key_values)


def test_logger_keys():
    model = PGPE("LinearPolicy", make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0), seed=0)
    collector = KeyCollector()
    model.set_logger(Logger(folder=None, output_formats=[collector]))
    model.learn(500)
    for key in (
        "rollout/ep_rew_mean",
        "time/fps",
        "train/mean_return",
        "train/max_return",
        "train/kl",
        "train/entropy",
        "train/std",
    ):
        assert key in collector.keys, key


def test_common_random_numbers():
    env = make_vec_env("InvertedPendulum-v5", n_envs=4, seed=0)
    for crn in (True, False):
        model = CEM("LinearPolicy", env, seed=0, population_size=6, common_random_numbers=crn, normalize_obs=False)
        _, callback = model._setup_learn(100)
        # six copies of one (mediocre) candidate: equal returns exactly when the reset seeds are shared
        theta = np.array([0.0, 0.0, 0.5, 0.0, 0.0])
        returns, _, _ = model._evaluate_population(np.tile(theta, (6, 1)), callback)
        assert (np.ptp(returns) == 0) == crn, returns


def test_n_episodes_averages_returns():
    env = make_vec_env(lambda: gym.wrappers.TimeLimit(PointEnv(horizon=10), 10), n_envs=3, seed=0)
    model = CEM(
        "LinearPolicy",
        env,
        seed=0,
        population_size=4,
        n_episodes=3,
        common_random_numbers=False,
        normalize_obs=False,
    )
    _, callback = model._setup_learn(100)
    returns, _, _ = model._evaluate_population(np.zeros((4, model.actor.dim)), callback)
    assert model.num_timesteps == 4 * 3 * 10
    episodes = np.array([ep["r"] for ep in model.ep_info_buffer])
    assert len(episodes) == 12
    np.testing.assert_allclose(np.sort(returns.repeat(3)).sum(), episodes.sum())


def test_bad_input_gets_clear_errors():
    with pytest.raises(ValueError, match="infinite bounds"):
        CEM("LinearPolicy", DummyVecEnv([lambda: PointEnv(low=-np.inf, high=np.inf)]))
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        CEM("MlpPolicy", fetch_env(1))
    with pytest.raises(ValueError, match="MultiInputPolicy needs a Dict"):
        CEM("MultiInputPolicy", "InvertedPendulum-v5", n_envs=1)
    with pytest.raises(ValueError, match="unsupported observation space"):
        CEM("LinearPolicy", DummyVecEnv([TupleObsEnv]))
    with pytest.raises(ValueError, match="VecNormalize is not supported"):
        CEM("LinearPolicy", VecNormalize(make_vec_env("InvertedPendulum-v5", n_envs=1)))
    with pytest.raises(ValueError, match="unknown env id"):
        CEM("LinearPolicy", "NoSuchEnv-v0")
    model = CEM("LinearPolicy", make_vec_env("InvertedPendulum-v5", n_envs=1), seed=0)
    with pytest.raises(ValueError, match="pass a vector of length 5"):
        model.set_actor_vector(np.zeros(4))
    with pytest.raises(ValueError, match="NaN or inf"):
        model.set_actor_vector(np.full(5, np.nan))
    nan_env = make_vec_env(lambda: PointEnv(nan_reward=True), n_envs=2)
    with pytest.raises(ValueError, match="NaN or infinite"):
        PGPE("LinearPolicy", nan_env, seed=0).learn(200)


def test_discrete_actions_learn_cartpole():
    model = CEM("LinearPolicy", make_vec_env("CartPole-v1", n_envs=4, seed=0), seed=0)
    model.learn(20_000)
    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=3)
    total = 0.0
    for _ in range(500):
        obs, r, term, trunc, _ = env.step(int(model.predict(obs)[0]))
        total += r
        if term or trunc:
            break
    assert total >= 400


def test_fetch_reach_dict_observations_run():
    env = fetch_env(4)
    for policy in ("LinearPolicy", "MultiInputPolicy"):
        model = CEM(
            policy,
            env,
            seed=0,
            population_size=8,
            policy_kwargs={} if policy == "LinearPolicy" else {"net_arch": [16]},
        )
        model.learn(400)  # one generation: 8 candidates x 50 steps
        assert model.n_generations == 1 and model.num_timesteps == 8 * 50
        assert all(ep["l"] == 50 and np.isfinite(ep["r"]) for ep in model.ep_info_buffer)
        assert set(model.obs_normalizer.keys) == {"achieved_goal", "desired_goal", "observation"}
        obs = env.reset()
        action, _ = model.predict(obs)
        assert action.shape == (4, 4) and np.all(np.abs(action) <= 1)
        buf = io.BytesIO()
        model.save(buf)
        buf.seek(0)
        loaded = CEM.load(buf, env=env)
        np.testing.assert_array_equal(loaded.predict(obs)[0], action)


def test_set_actor_vector_moves_policy_and_search():
    model = CEM("LinearPolicy", make_vec_env("InvertedPendulum-v5", n_envs=1), seed=0, normalize_obs=False)
    v = np.arange(5, dtype=float)
    model.set_actor_vector(v)
    np.testing.assert_array_equal(model.search.mean, v)
    np.testing.assert_allclose(model.policy.action_net.weight.detach().numpy().ravel(), v[:4])
    obs = np.ones((1, 4), dtype=np.float32)
    np.testing.assert_allclose(model.predict(obs)[0], np.clip([[v[:4].sum() + v[4]]], -3, 3))


def test_device_and_types():
    model = CEM("LinearPolicy", make_vec_env("InvertedPendulum-v5", n_envs=1), seed=0)
    assert isinstance(model.policy, LinearPolicy)
    assert model.device == th.device("cpu")


def test_subproc_vec_env_gives_the_same_run_as_dummy_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    results = []
    for vec_env_cls in (DummyVecEnv, SubprocVecEnv):
        env = make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0, vec_env_cls=vec_env_cls)
        model = PGPE("LinearPolicy", env, seed=3, population_size=6)
        model.learn(2000)
        results.append((model.num_timesteps, model.get_actor_vector()))
        env.close()
    assert results[0][0] == results[1][0]
    np.testing.assert_array_equal(results[0][1], results[1][1])


def test_contextual_reps_draws_candidates_for_each_episode_context(tmp_path):
    env = fetch_env(4)
    model = REPS(
        "GoalErrorPolicy", env, seed=0, context="desired_goal", population_size=8, sigma=0.5, context_features="linear"
    )
    assert model.search.context_dim == 3 and model.normalize_obs
    assert model.obs_normalizer.moments["achieved_goal"] is model.obs_normalizer.moments["desired_goal"]
    drawn = []
    original_ask = model.search.ask

    def recording_ask(n=None, contexts=None):
        drawn.append(np.array(contexts))
        return original_ask(n, contexts=contexts)

    model.search.ask = recording_ask
    model.learn(400)  # one generation: 8 candidates x 50 steps
    assert model.n_generations == 1 and len(drawn) == 8
    contexts = np.concatenate(drawn)
    assert len({tuple(c) for c in contexts.round(6)}) == 8  # each candidate has its own goal
    # predict acts with M phi(c) for the goal of the observation it is given
    obs = env.reset()
    actions, _ = model.predict(obs)
    for k in range(4):
        model.actor.set_vector(model.search.mean_for(obs["desired_goal"][k : k + 1])[0])
        single = model.obs_normalizer.normalize({key: v[k : k + 1] for key, v in obs.items()})
        np.testing.assert_allclose(actions[k], model.policy.predict(single, deterministic=True)[0][0], atol=1e-5)
    single_obs = {key: v[0] for key, v in obs.items()}
    np.testing.assert_allclose(model.predict(single_obs)[0], actions[0], atol=1e-6)
    model.save(tmp_path / "ctx.zip")
    loaded = REPS.load(tmp_path / "ctx.zip", env=env)
    np.testing.assert_allclose(loaded.predict(obs)[0], actions, atol=1e-6)


def record_told_contexts(model) -> list:
    """The contexts each ``search.tell`` of ``model`` is given, appended to the returned list as they come."""
    told = []
    original_tell = model.search.tell

    def recording_tell(thetas, returns, contexts=None):
        told.append(np.array(contexts))
        return original_tell(thetas, returns, contexts)

    model.search.tell = recording_tell
    return told


@pytest.mark.parametrize("algo", [REPS, MORE])
def test_candidates_per_context_share_a_goal(algo):
    env = fetch_env(4)
    model = algo("GoalErrorPolicy", env, seed=1, context="desired_goal", population_size=12, candidates_per_context=3)
    assert model.search.name == f"contextual_{algo.__name__.lower()}"
    # GoalErrorPolicy reads the goal itself: by default the search mean does not depend on it
    assert model.search.gain.shape[1] == 1 and model._group_size() == 3
    told = record_told_contexts(model)
    model.learn(600)  # one generation: 12 candidates x 50 steps
    contexts = told[0]
    # groups of three consecutive candidates played the same goal, the four groups different ones
    np.testing.assert_array_equal(contexts[0::3], contexts[1::3])
    np.testing.assert_array_equal(contexts[0::3], contexts[2::3])
    assert len({tuple(c) for c in contexts.round(6)}) == 4
    with pytest.raises(ValueError, match="candidates_per_context must be >= 1"):
        algo("GoalErrorPolicy", env, context="desired_goal", candidates_per_context=0)
    default = algo("GoalErrorPolicy", env, context="desired_goal")
    assert default._group_size() == default.population_size  # one goal per generation
    linear = algo("GoalErrorPolicy", env, context="desired_goal", context_features="linear")
    assert linear.search.gain.shape[1] == 4 and linear._group_size() == 1
    with pytest.raises(ValueError, match="context_features must be"):
        algo("GoalErrorPolicy", env, context="desired_goal", context_features="cubic")


def test_context_errors():
    with pytest.raises(ValueError, match="not a key of the observation space"):
        REPS("GoalErrorPolicy", fetch_env(1), context="goal")
    with pytest.raises(ValueError, match="has no contextual form"):
        CEM("GoalErrorPolicy", fetch_env(1), context="desired_goal")
    with pytest.raises(ValueError, match="GoalErrorPolicy needs a Dict observation space"):
        CEM("GoalErrorPolicy", make_vec_env("InvertedPendulum-v5", n_envs=1))


def test_index_contexts_read_entries_of_a_flat_observation_and_save_as_plain_data(tmp_path):
    env = make_vec_env("InvertedPendulum-v5", n_envs=2, seed=0)
    model = REPS("LinearPolicy", env, seed=0, context=(1, 3), population_size=4, normalize_obs=False)
    assert model.context == [1, 3] and model.search.context_dim == 2
    told = record_told_contexts(model)
    model.learn(200)
    obs = env.reset()
    np.testing.assert_array_equal(model.contexts_of(obs), obs[:, [1, 3]].astype(np.float64))
    assert told and told[0].shape == (4, 2)
    # predict acts with M phi(c) for each observation's entries 1 and 3
    actions, _ = model.predict(obs, deterministic=True)
    for k in range(2):
        model.actor.set_vector(model.search.mean_for(obs[k : k + 1, [1, 3]].astype(np.float64))[0])
        np.testing.assert_allclose(actions[k], model.policy.predict(obs[k : k + 1])[0][0], atol=1e-6)
    model.save(tmp_path / "ctx.zip")
    loaded = hub.load_checkpoint(tmp_path / "ctx.zip", algo=REPS, env=env)  # pickle-free: the indices are JSON
    assert loaded.context == [1, 3]
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], actions, atol=1e-6)
    for bad, match in [
        ([], "non-empty list of indices"),
        ([1, 1], "must be distinct"),
        ([4], r"must be indices in \[0, 4\)"),
        ([True], "non-empty list of indices"),
        (2.0, "non-empty list of indices"),
        ([2**63], "entries >= 0"),
        ([-1], "entries >= 0"),
        (th.nn.Identity, "not a class"),
    ]:
        with pytest.raises(ValueError, match=match):
            REPS("LinearPolicy", env, context=bad)
    with pytest.raises(ValueError, match="indexes a flat Box observation"):
        REPS("GoalErrorPolicy", fetch_env(1), context=[0])
    np.testing.assert_array_equal(model.contexts_of(obs[0]), obs[:1, [1, 3]])  # one observation: a batch of one
