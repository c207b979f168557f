"""What an env or an optimizer hands the engines: NaN/inf observations and rewards, endless episodes, diverged
search distributions (stop() criteria, non-finite candidates and actions), and malformed PettingZoo envs.

Each test reproduces a finding of issue 12 (sections 5 and 6) and shows it refused with a clear error, or survived.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from pettingzoo import ParallelEnv
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import KVWriter, Logger
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from sb3_policysearch import (
    CEM,
    CMAES,
    GPOMDP,
    MORE,
    NAC,
    PGPE,
    PI2CMA,
    REINFORCE,
    REPS,
    RWR,
    SNES,
    TRCMAES,
    TRPO,
    XNES,
)
from sb3_policysearch.common.episode_buffer import (
    DEFAULT_MAX_EPISODE_STEPS,
    EndlessEpisodeError,
    check_observations,
    resolve_episode_step_cap,
)
from sb3_policysearch.common.normalization import ObsNormalizer
from sb3_policysearch.episodic.base import SearchDivergedError
from sb3_policysearch.multiagent import ParameterSharingVecEnv
from tests.envs import PointEnv

EPISODIC = [CEM, CMAES, MORE, PGPE, PI2CMA, REPS, RWR, SNES, TRCMAES, XNES]
ACTION_BASED = [TRPO, NAC, REINFORCE, GPOMDP]
PROBE = np.array([[0.3, -0.2], [1.5, 0.7]], dtype=np.float32)


class FaultyPoint(PointEnv):
    """PointEnv (episodes of 8 steps) that returns a bad value at step ``at`` of every episode, and records
    whether it was ever sent a NaN action."""

    def __init__(self, fault: str | None = None, at: int = 5):
        super().__init__(horizon=8)
        self.fault, self.at, self.got_nan_action = fault, at, False

    def step(self, action):
        self.got_nan_action |= bool(np.isnan(action).any())
        obs, reward, terminated, truncated, info = super().step(action)
        if self.t == self.at and self.fault in ("nan", "inf"):
            obs = obs.copy()
            obs[1] = np.nan if self.fault == "nan" else np.inf
        if self.t == self.at and self.fault == "nan_reward":
            reward = float("nan")
        return obs, reward, terminated, truncated, info


def venv(fault: str | None = None, n: int = 2) -> DummyVecEnv:
    return DummyVecEnv([lambda: FaultyPoint(fault) for _ in range(n)])


def snapshot(model) -> dict[str, np.ndarray]:
    out = {"predict": model.predict(PROBE)[0], "actor": model.get_actor_vector(), "mean": model.search.mean}
    if model.obs_normalizer is not None:
        m = model.obs_normalizer.moments[None]
        out.update(obs_mean=m.mean.copy(), obs_var=m.var.copy(), obs_count=np.array(m.count))
    return out


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


# ---------------------------------------------------------------------- 5: NaN / inf observations
@pytest.mark.parametrize("fault", ["nan", "inf"])
@pytest.mark.parametrize("algo", EPISODIC)
def test_episodic_non_finite_observation_is_named_and_poisons_nothing(algo, fault):
    """Issue 12 §5: one NaN observation was taken in by the normaliser, committed at the next generation and made
    ``predict`` NaN for good (also after save/load); the first error blamed the rewards."""
    model = algo("LinearPolicy", venv(), seed=0).learn(200)
    before = snapshot(model)
    model.set_env(venv(fault))
    shown = "nan" if fault == "nan" else "inf"
    with pytest.raises(ValueError, match=rf"non-finite observation in VecEnv slot \d: entries \[1\] = \[{shown}\]"):
        model.learn(200, reset_num_timesteps=False)
    assert_same(snapshot(model), before)
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    np.testing.assert_array_equal(algo.load(buffer).predict(PROBE)[0], before["predict"])
    # the env fixed, training goes on from an unpoisoned model
    model.set_env(venv())
    model.learn(400, reset_num_timesteps=False)
    after = snapshot(model)
    assert all(np.all(np.isfinite(v)) for v in after.values())
    assert not np.array_equal(after["actor"], before["actor"])


@pytest.mark.parametrize("algo", ACTION_BASED)
def test_action_based_non_finite_observation_is_named(algo):
    """Issue 12 §5: TRPO, NAC, REINFORCE and GPOMDP failed with torch's "Expected parameter loc"."""
    model = algo("MlpPolicy", venv(n=1), n_episodes=2, seed=0, policy_kwargs={"net_arch": [4]})
    before = [p.detach().clone() for p in model.policy.parameters()]
    with pytest.raises(ValueError, match=r"non-finite observation in VecEnv slot 0: entries \[1\] = \[nan\]") as info:
        model.set_env(venv("nan", n=1))
        model.learn(64)
    assert "Expected parameter" not in str(info.value)
    for old, new in zip(before, model.policy.parameters(), strict=True):
        assert bool((old == new).all())


def test_dict_observation_names_the_key():
    obs = {"a": np.zeros((3, 2)), "goal": np.array([[0.0, 1.0], [2.0, np.inf], [0.0, 0.0]])}
    with pytest.raises(ValueError, match=r"observation\['goal'\] in VecEnv slot 1: entries \[1\] = \[inf\]"):
        check_observations(obs)
    check_observations({"i": np.full((2, 2), 7)})  # integer observations cannot be NaN: nothing to check


def test_normaliser_refuses_to_commit_non_finite_statistics():
    """The normaliser's own guard: a NaN that reaches it is dropped, never merged into the statistics."""
    norm = ObsNormalizer(spaces.Box(-np.inf, np.inf, (2,), np.float32))
    norm.accumulate(np.ones((2, 2)))
    norm.commit()
    mean, var = norm.moments[None].mean.copy(), norm.moments[None].var.copy()
    norm.accumulate(np.array([[1.0, np.nan], [2.0, 2.0]]))
    with pytest.raises(ValueError, match="NaN or inf"):
        norm.commit()
    np.testing.assert_array_equal(norm.moments[None].mean, mean)
    np.testing.assert_array_equal(norm.moments[None].var, var)
    norm.accumulate(np.full((2, 2), 3.0))
    norm.commit()  # the dropped rows are gone: only the 2 new ones are merged
    assert norm.count == 4 and np.all(np.isfinite(norm.normalize(PROBE)))
    norm.accumulate(np.full((2, 2), 5.0))
    norm.discard()
    norm.commit()
    assert norm.count == 4


# ---------------------------------------------------------------------- 5: NaN / inf rewards
def test_non_finite_reward_is_named_not_the_returns():
    """The episodic error blamed "returns of candidates", the action-based one a whole rollout: name the slots."""
    model = CEM("LinearPolicy", venv("nan_reward"), seed=0)
    with pytest.raises(ValueError, match=r"NaN or infinite rewards in VecEnv slots \[0, 1\]: \[nan, nan\]"):
        model.learn(100)
    trpo = TRPO("MlpPolicy", venv("nan_reward", n=1), n_steps=16, seed=0)
    with pytest.raises(ValueError, match=r"NaN or infinite rewards in VecEnv slots \[0\]"):
        trpo.learn(32)


# ---------------------------------------------------------------------- 5: endless episodes
class EndlessPoint(PointEnv):
    """Never terminates nor truncates; declares a time limit of 30 steps in its spec (as ``gym.make(...)
    .unwrapped`` or an env registered with ``max_episode_steps`` but built without its TimeLimit)."""

    def __init__(self, spec_limit: int | None = 30):
        super().__init__(horizon=10**9)
        if spec_limit is not None:
            self.spec = EnvSpec("Endless-v0", max_episode_steps=spec_limit)


class StepGuard(BaseCallback):
    """Fails the test (instead of hanging it) when training plays far past the expected cap."""

    def __init__(self, limit: int):
        super().__init__()
        self.limit = limit

    def _on_step(self) -> bool:
        assert self.num_timesteps < self.limit, f"still running after {self.num_timesteps} steps: no episode cap"
        return True


def test_episodic_endless_episode_raises_at_the_cap():
    """Issue 12 §5: episodic ``learn(500)`` on an env whose episodes never end was still running at 187,920 steps."""
    env = DummyVecEnv([EndlessPoint, EndlessPoint])
    model = CEM("LinearPolicy", env, seed=0)
    with pytest.raises(EndlessEpisodeError, match=r"run 30 steps without ending.*max_episode_steps=30.*TimeLimit"):
        model.learn(500, callback=StepGuard(2_000))
    assert isinstance(EndlessEpisodeError("x"), RuntimeError)  # what the action-based cap raised before
    explicit = CEM("LinearPolicy", DummyVecEnv([EndlessPoint]), seed=0, max_episode_steps=12)
    with pytest.raises(EndlessEpisodeError, match="run 12 steps"):
        explicit.learn(500, callback=StepGuard(2_000))
    # an episode of exactly the cap is fine
    CEM("LinearPolicy", DummyVecEnv([lambda: PointEnv(horizon=12)]), seed=0, max_episode_steps=12).learn(300)
    with pytest.raises(ValueError, match="max_episode_steps must be >= 1"):
        CEM("LinearPolicy", env, max_episode_steps=0)


@pytest.mark.parametrize("algo", [TRPO, REINFORCE])
def test_action_based_endless_episode_raises_at_the_same_cap(algo):
    """Issue 12 §5: with ``n_episodes`` the action-based rollouts raised only after 1e6 VecEnv steps."""
    model = algo("MlpPolicy", DummyVecEnv([EndlessPoint]), n_episodes=1, seed=0, policy_kwargs={"net_arch": [4]})
    with pytest.raises(EndlessEpisodeError, match=r"run 30 steps without ending.*max_episode_steps=30"):
        model.learn(500, callback=StepGuard(2_000))
    capped = algo("MlpPolicy", DummyVecEnv([EndlessPoint]), n_episodes=1, seed=0, max_episode_steps=7)
    with pytest.raises(EndlessEpisodeError, match="run 7 steps"):
        capped.learn(500, callback=StepGuard(2_000))


def test_episode_step_cap_default():
    assert resolve_episode_step_cap(DummyVecEnv([lambda: EndlessPoint(None)]), None) == DEFAULT_MAX_EPISODE_STEPS
    assert resolve_episode_step_cap(DummyVecEnv([EndlessPoint]), None) == 30
    mixed = DummyVecEnv([EndlessPoint, lambda: EndlessPoint(None)])
    assert resolve_episode_step_cap(mixed, None) == DEFAULT_MAX_EPISODE_STEPS  # a slot without a limit
    assert resolve_episode_step_cap(mixed, 5) == 5


# ---------------------------------------------------------------------- 6: stop() in the engine
class Flat(PointEnv):
    """Constant reward: every generation says nothing, CMA-ES's tolfun fires."""

    def __init__(self):
        super().__init__(horizon=2)

    def step(self, action):
        obs, _, terminated, truncated, info = super().step(action)
        return obs, 1.0, terminated, truncated, info


class Recorder(KVWriter):
    def __init__(self):
        self.rows: list[dict] = []

    def write(self, key_values, key_excluded, step=0):
        self.rows.append(dict(key_values))


def flat_cmaes(**kwargs) -> CMAES:
    model = CMAES("LinearPolicy", DummyVecEnv([Flat, Flat]), seed=0, **kwargs)
    recorder = Recorder()
    model.set_logger(Logger(folder=None, output_formats=[recorder]))
    model.recorder = recorder
    return model


def test_stop_criteria_are_logged_and_warned_once():
    """Issue 12 §6: CMA-ES run past its own stop() grew sigma to 1e154 and raised OverflowError; the engine never
    looked at stop()."""
    model = flat_cmaes()
    with pytest.warns(UserWarning, match=r"termination criteria \['\w+'.*\] are met .*CMAESOptimizer") as record:
        model.learn(1_000)
    stops = [row["train/stop"] for row in model.recorder.rows]
    assert stops[0] == "none" and stops[-1] != "none"
    named = {c for row in stops if row != "none" for c in row.split(", ")}
    assert sum("termination criteria" in str(w.message) for w in record) <= len(named)  # once per criterion
    assert model.num_timesteps >= 1_000  # "warn" goes on


def test_on_stop_stop_ends_learn_cleanly():
    model = flat_cmaes(on_stop="stop")
    with pytest.warns(UserWarning, match="learn\\(\\) ends"):
        model.learn(100_000)
    assert model.num_timesteps < 5_000
    assert model.recorder.rows[-1]["train/stop"] != "none" and np.all(np.isfinite(model.get_actor_vector()))


def test_on_stop_restart_is_ipop_for_cmaes():
    model = flat_cmaes(on_stop="restart")
    lam = model.search.population_size
    with pytest.warns(UserWarning, match="re-initialised"):
        model.learn(1_000)
    assert model.n_search_restarts >= 1 and model.search.population_size == lam * 2**model.n_search_restarts
    assert model.recorder.rows[-1]["train/search_restarts"] == model.n_search_restarts
    assert np.isfinite(model.search.sigma) and model.search.sigma < 1e3
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    assert CMAES.load(buffer).n_search_restarts == model.n_search_restarts


def test_on_stop_restart_reinitialises_other_optimizers():
    model = CEM("LinearPolicy", venv(), seed=0, sigma=0.4, on_stop="restart")
    initial = model.get_actor_vector()
    model.learn(200)
    assert not np.array_equal(model.search.mean, initial)
    model.search.stop = lambda: ["fake_criterion"]  # a fake optimizer state that asks for a stop
    with pytest.warns(UserWarning, match=r"\['fake_criterion'\].*re-initialised"):
        model.learn(100, reset_num_timesteps=False)
    assert model.n_search_restarts == 1
    # the fresh distribution: initial mean and sigma (the restart happened after the generation's update)
    np.testing.assert_allclose(model.search.mean, initial)
    np.testing.assert_allclose(np.sqrt(np.diag(model.search.cov)), 0.4)
    np.testing.assert_allclose(model.get_actor_vector(), initial, rtol=1e-6)
    model.learn(200, reset_num_timesteps=False)  # and it trains on
    with pytest.raises(ValueError, match="on_stop must be one of"):
        CEM("LinearPolicy", venv(), on_stop="ignore")


@pytest.mark.parametrize(
    ("value", "found"),
    [
        (np.zeros(3), r"an array of shape \(3,\)"),
        (np.zeros((6, 2)), r"an array of shape \(6, 2\)"),
        (np.array([0.0, np.nan, 0, 0, 0, 0]), "a vector with NaN, inf or entries beyond float32"),
        (np.array([0.0, 1e39, 0, 0, 0, 0]), "a vector with NaN, inf or entries beyond float32"),
        (np.ones(6, dtype=bool), "an array of dtype bool"),
        ("zeros", "an object of type str"),
        (np.array([0, np.inf, 0, 0, 0, 0], dtype=np.float16), "a vector with NaN, inf or entries beyond float32"),
    ],
)
def test_crafted_initial_search_mean_is_refused_at_load(tmp_path, value, found):
    """The saved initial mean, where ``on_stop="restart"`` starts the search again, rewritten in a downloaded zip:
    refused by ``load_checkpoint`` with an error that names it, not at a restart deep into training (before the
    check a wrong length loaded, and the first restart raised from inside the optimizer; a 2-D one was flattened).
    A float16 inf is compared in float64: under NumPy 2 the float32 bound would round to float16 inf."""
    import json
    import zipfile

    from sb3_policysearch.common.safe_state import STATE_ENTRY, encode
    from sb3_policysearch.hub import load_checkpoint
    from tests.helpers import rewrite

    model = CEM("LinearPolicy", venv(), seed=0, population_size=4, on_stop="restart")
    assert model.actor.dim == 6
    model.learn(64).save(tmp_path / "honest.zip")
    with zipfile.ZipFile(tmp_path / "honest.zip") as archive:
        document = json.loads(archive.read(STATE_ENTRY))
    np.testing.assert_array_equal(load_checkpoint(tmp_path / "honest.zip")._initial_search_mean, np.zeros(6))
    document["attributes"]["_initial_search_mean"] = encode(value)
    rewrite(tmp_path / "honest.zip", tmp_path / "bad.zip", {STATE_ENTRY: json.dumps(document).encode()})
    with pytest.raises(ValueError, match=rf"bad.zip: the saved initial search mean .*holds {found}"):
        load_checkpoint(tmp_path / "bad.zip", env=venv())


def test_numerical_failure_of_an_update_names_the_optimizer():
    model = CMAES("LinearPolicy", venv(), seed=0)

    def overflow(*args, **kwargs):
        raise OverflowError("(34, 'Numerical result out of range')")

    model.search._update = overflow
    with pytest.raises(
        SearchDivergedError, match=r"update of CMAESOptimizer at generation 0, sigma 0.5.*OverflowError"
    ):
        model.learn(100)


# ---------------------------------------------------------------------- 6: candidates and actions
def test_non_finite_candidates_never_reach_the_env():
    """Issue 12 §6: a diverged MORE sent NaN controls to MuJoCo and the error blamed the env's rewards."""
    model = CEM("LinearPolicy", venv(), seed=0)
    model.learn(100)
    model.search.dist.mean[3] = np.nan  # a fake optimizer state made non-finite
    with pytest.raises(
        SearchDivergedError, match=r"cannot play \(\d+ NaN.*CEMOptimizer at generation 1.*NON-FINITE mean"
    ):
        model.learn(100)
    assert not any(model.env.get_attr("got_nan_action"))
    model.search.dist.mean[3] = 0.0
    model.search.dist.chol *= 1e100  # finite in float64, beyond the actor's float32
    with pytest.raises(
        SearchDivergedError, match=r"0 NaN, 0 inf and \d+ finite entries beyond float32.*std in \[\S+e\+(99|100), "
    ):
        model.learn(100)


class ConstantObs(PointEnv):
    got_nan_action = False

    def step(self, action):
        self.got_nan_action |= bool(np.isnan(action).any())
        _, reward, terminated, truncated, info = super().step(np.nan_to_num(action))
        return np.full(2, 10.0, np.float32), reward, terminated, truncated, info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.full(2, 10.0, np.float32), {}


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning", "ignore:invalid value:RuntimeWarning")
def test_nan_actions_from_finite_candidates_never_reach_the_env():
    """Finite but huge candidates overflow an MLP to inf - inf = NaN; ``np.clip`` lets NaN through."""
    env = DummyVecEnv([ConstantObs, ConstantObs])
    model = CEM(
        "MlpPolicy", env, seed=0, normalize_obs=False, policy_kwargs={"net_arch": [2], "activation_fn": nn.ReLU}
    )
    policy_net, action_net = model.policy.mlp_extractor.policy_net[0], model.policy.action_net
    policy_net.weight.data.fill_(3e38)  # h = relu(3e38 * 20) = inf
    action_net.weight.data[:] = nn.init.zeros_(action_net.weight.data)
    action_net.weight.data[:, 0], action_net.weight.data[:, 1] = 1.0, -1.0  # inf - inf
    vector = model.get_actor_vector()
    assert np.all(np.isfinite(vector))
    model.search.set_mean(vector)
    model.search.dist.chol *= 1e-30
    with pytest.raises(SearchDivergedError, match=r"NaN actions in VecEnv slots \[0, 1\].*CEMOptimizer at gen"):
        model.learn(100)
    assert not any(env.get_attr("got_nan_action"))


# ---------------------------------------------------------------------- 5: ParameterSharingVecEnv
class TwoAgents(ParallelEnv):
    """Agents "a" and "b", 1-D observations; ``extra`` is an agent it plays but does not list; ``shape`` the shape
    of "b"'s observation from step ``bad_at`` on (0: at reset)."""

    metadata = {"name": "two_agents"}
    possible_agents = ["a", "b"]
    extra: str | None = None
    shape: tuple[int, ...] = (1,)
    bad_at = 0

    def observation_space(self, agent):
        return spaces.Box(-100, 100, (1,), np.float32)

    def action_space(self, agent):
        return spaces.Box(-1, 1, (1,), np.float32)

    def _obs(self):
        out = {a: np.full(1, self.t, np.float32) for a in self.agents}
        if self.t >= self.bad_at and "b" in out:
            out["b"] = np.full(self.shape, self.t, np.float32)
        return out

    def reset(self, seed=None, options=None):
        self.t = 0
        self.agents = [*self.possible_agents, *([self.extra] if self.extra else [])]
        return self._obs(), {a: {} for a in self.agents}

    late: str | None = None  # an unlisted agent that joins at step 1, without an observation

    def step(self, actions):
        self.t += 1
        if self.late and self.t == 1:
            self.agents = [*self.agents, self.late]
        if self.t == 3:
            self.agents = []
        obs = {a: o for a, o in self._obs().items() if a != self.late}
        return obs, {a: 0.0 for a in actions}, {a: self.t == 3 for a in actions}, {}, {}


def make(**attrs):
    return type("Custom", (TwoAgents,), attrs)


def test_parameter_sharing_refuses_agents_outside_possible_agents():
    """The unknown agent got no slot, and its copy never reset: every slot padded forever."""
    env = ParameterSharingVecEnv(make(extra="c"), n_envs=2)
    with pytest.raises(ValueError, match=r"copy 0 returned observations at reset for the agents \['c'\].*\['a', 'b'\]"):
        env.reset()
    late = ParameterSharingVecEnv(make(late="d"))
    late.reset()
    with pytest.raises(ValueError, match=r"copy 0 returned env.agents for the agents \['d'\]"):
        late.step(np.zeros((2, 1), np.float32))


def test_parameter_sharing_names_wrong_observation_shapes():
    with pytest.raises(ValueError, match=r"shape \(2,\) for agent 'b'.*\(shape \(1,\)\)"):
        ParameterSharingVecEnv(make(shape=(2,))).reset()
    env = ParameterSharingVecEnv(make(shape=(3, 1), bad_at=2))
    env.reset()
    env.step(np.zeros((2, 1), np.float32))
    with pytest.raises(ValueError, match=r"copy 0 returned an observation of shape \(3, 1\) for agent 'b'"):
        env.step(np.zeros((2, 1), np.float32))
    # unit axes may differ: a (1, 1) observation for a (1,) space is the same data
    ok = ParameterSharingVecEnv(make(shape=(1, 1)))
    assert ok.reset().shape == (2, 1)


class Silent(ParallelEnv):
    """Observation of "b" broadcast silently into a 3-D slot before: shape (1,) for a (3,) space."""

    metadata = {"name": "silent"}
    possible_agents = ["a", "b"]

    def observation_space(self, agent):
        return spaces.Box(-1, 1, (3,), np.float32)

    def action_space(self, agent):
        return spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        self.agents = list(self.possible_agents)
        return {"a": np.zeros(3, np.float32), "b": np.ones(1, np.float32)}, {}

    def step(self, actions):  # pragma: no cover - never reached
        raise AssertionError


def test_parameter_sharing_does_not_broadcast_observations():
    with pytest.raises(ValueError, match=r"shape \(1,\) for agent 'b'.*\(shape \(3,\)\)"):
        ParameterSharingVecEnv(Silent).reset()


def test_a_robosuite_id_without_robosuite_names_the_extra():
    """The ``robosuite/...`` ids are registered on import whether or not robosuite is installed; making one
    without it says which extra to install."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "sys.modules['robosuite'] = None  # as if it were not installed\n"
        "import gymnasium as gym, sb3_policysearch\n"
        "try:\n"
        "    gym.make('robosuite/Lift-Panda-v0')\n"
        "except ImportError as exc:\n"
        "    assert \"pip install 'sb3-policysearch[robotics]'\" in str(exc), exc\n"
        "else:\n"
        "    raise AssertionError('no ImportError')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
