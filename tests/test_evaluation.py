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
from sb3_policysearch.common.vec_env import SubsetSubprocVecEnv, padded_subset_stepper, reset_slot, subset_stepper
from tests.envs import VariedLengthEnv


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


class NaNRewardEnv(VariedLengthEnv):
    """A ``VariedLengthEnv`` whose reward is NaN on its third step."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, float("nan") if self.n_steps == 3 else reward, terminated, truncated, info


def test_padded_step_is_dummy_vec_env_step_for_the_slots_asked_for():
    a, b = _venv(n=4), _venv(n=4)
    a.seed(5), b.seed(5)
    obs_a, obs_b = a.reset(), b.reset()
    step = padded_subset_stepper(a)
    assert step is not None
    assert padded_subset_stepper(b) is not None
    assert padded_subset_stepper(_venv(PlainDummyVecEnv)) is None and padded_subset_stepper(VecMonitor(_venv())) is None
    actions = np.array([[0.5], [-0.5], [0.2], [-0.1]], dtype=np.float32)
    all_slots, ended = np.arange(4), 0
    for _ in range(15):  # every slot: what DummyVecEnv.step gives, every slot done at least once (lengths <= 12)
        obs_a, rew_a, done_a, infos_a, finished, finite = step(actions, all_slots, obs_a)
        obs_b, rew_b, done_b, infos_b = b.step(actions)
        np.testing.assert_array_equal(obs_a, obs_b)
        assert rew_a.dtype == rew_b.dtype and done_a.dtype == done_b.dtype
        np.testing.assert_array_equal(rew_a, rew_b)
        np.testing.assert_array_equal(done_a, done_b)
        assert finished == np.flatnonzero(done_b).tolist() and finite
        for ia, ib in zip(infos_a, infos_b, strict=True):
            assert ia.keys() == ib.keys() and ia["TimeLimit.truncated"] == ib["TimeLimit.truncated"]
            if "terminal_observation" in ib:
                np.testing.assert_array_equal(ia["terminal_observation"], ib["terminal_observation"])
        ended += len(finished)
    assert ended >= 4
    # a subset: the others keep their observations (the input is not changed), reward 0, not done, no info
    before = obs_a.copy()
    n_before = [e.n_steps for e in a.get_attr("unwrapped")]
    obs_s, rew_s, done_s, infos_s, finished, finite = step(actions, np.array([1, 3]), obs_a)
    np.testing.assert_array_equal(obs_a, before)
    np.testing.assert_array_equal(obs_s[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(obs_s[[1, 3]], a.buf_obs[None][[1, 3]])
    assert rew_s[0] == rew_s[2] == 0.0 and rew_s[1] >= 1.0 and rew_s[3] >= 1.0
    assert not done_s[0] and not done_s[2] and infos_s[0] == infos_s[2] == {}
    assert finished == np.flatnonzero(done_s).tolist() and set(finished) <= {1, 3}
    assert [e.n_steps for e in a.get_attr("unwrapped")] == [n + d for n, d in zip(n_before, [0, 1, 0, 1], strict=True)]


def test_padded_step_flags_a_nan_reward_and_the_engine_names_it():
    venv = DummyVecEnv([lambda: NaNRewardEnv() for _ in range(2)])
    step = padded_subset_stepper(venv)
    assert step is not None
    obs, actions = venv.reset(), np.zeros((2, 1), dtype=np.float32)
    flags = [step(actions, np.array([0]), obs)[5] for _ in range(4)]
    assert flags == [True, True, False, True]  # slot 0 alone steps: its third reward is NaN
    with pytest.raises(ValueError, match="NaN or infinite rewards in VecEnv slots"):
        CEM("LinearPolicy", DummyVecEnv([lambda: NaNRewardEnv() for _ in range(2)]), seed=0).learn(50)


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


class RecordingEvaluator:
    """A population evaluator that plays locally and records what the engine handed it (the seam of issue 19)."""

    def __init__(self, shift_seeds: int = 0) -> None:
        from sb3_policysearch.episodic.evaluation import LocalPopulationEvaluator

        self.local = LocalPopulationEvaluator()
        self.shift_seeds = shift_seeds
        self.seeds: list[np.ndarray] = []
        self.setups = 0

    def setup(self, setup) -> None:
        self.setups += 1
        self.local.setup(setup)

    def evaluate(self, generation, hooks):
        from dataclasses import replace

        self.seeds.append(generation.seeds.copy())
        return self.local.evaluate(replace(generation, seeds=generation.seeds + self.shift_seeds), hooks)

    def close(self) -> None:
        pass


def test_custom_population_evaluator_sees_seeds_and_matches_local():
    """The engine draws every job's seed and hands it over; an evaluator that plays them gives the local result,
    and one that plays other seeds does not (the seeds are what it plays)."""

    def run(evaluator):
        model = CMAES("LinearPolicy", _venv(), seed=3, population_size=6, sigma=0.5, population_evaluator=evaluator)
        model.learn(300)
        return model

    default = run(None)
    recorder = RecordingEvaluator()
    recorded = run(recorder)
    assert np.array_equal(recorded.actor.get_vector(), default.actor.get_vector())
    assert [ep["r"] for ep in recorded.ep_info_buffer] == [ep["r"] for ep in default.ep_info_buffer]
    assert len(recorder.seeds) == recorded.n_generations == recorder.setups
    # common random numbers: one seed per generation, shared by its 6 jobs, and a new one each generation
    assert all(s.shape == (6,) and len(set(s.tolist())) == 1 for s in recorder.seeds)
    assert len({int(s[0]) for s in recorder.seeds}) == len(recorder.seeds)
    shifted = run(RecordingEvaluator(shift_seeds=1))
    assert [ep["r"] for ep in shifted.ep_info_buffer] != [ep["r"] for ep in default.ep_info_buffer]


def test_population_evaluator_is_not_saved_and_load_accepts_one(tmp_path):
    import zipfile

    recorder = RecordingEvaluator()
    model = CMAES("LinearPolicy", _venv(), seed=3, population_size=6, sigma=0.5, population_evaluator=recorder)
    model.learn(100)
    model.save(tmp_path / "m.zip")
    with zipfile.ZipFile(tmp_path / "m.zip") as archive:
        data = archive.read("data").decode()
    assert "population_evaluator" not in data and "RecordingEvaluator" not in data
    n_before = len(recorder.seeds)
    again = RecordingEvaluator()
    loaded = CMAES.load(tmp_path / "m.zip", env=_venv(), population_evaluator=again)
    assert loaded.population_evaluator is again
    loaded.learn(100, reset_num_timesteps=False)
    assert again.seeds and len(recorder.seeds) == n_before
    plain = CMAES.load(tmp_path / "m.zip", env=_venv())
    assert plain.population_evaluator is None
