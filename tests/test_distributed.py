"""Population evaluation on Ray (issue 19): the same seeded run gives the same bits on Ray workers as locally, a
worker that dies mid-generation changes nothing, and bad input gets the local error.

These tests run on a local Ray instance with 2 CPUs. Without Ray installed they are skipped, unless
``SB3PS_REQUIRE_RAY=1`` (set by ``.ci/run``) makes that a failure.
"""

from __future__ import annotations

import functools
import os
import pathlib
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

from sb3_policysearch import CMAES, MORE, PI2CMA, REPS
from tests.envs import ContextPointEnv, CrashingPointEnv, PointEnv

if os.environ.get("SB3PS_REQUIRE_RAY") == "1":
    import ray
else:
    ray = pytest.importorskip("ray")

from sb3_policysearch.distributed import RayPopulationEvaluator, WorkerLostError


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    if ray.is_initialized():
        ray.shutdown()
    # Ray nices its workers to 15: on a box busy with other work they would crawl (and the tests with them)
    os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))}},
    )
    yield
    ray.shutdown()


class Recorder(BaseCallback):
    """What the callbacks see: ``num_timesteps`` at every call, and the finished slots of each call."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[int, tuple[int, ...]]] = []

    def _on_step(self) -> bool:
        self.calls.append((self.num_timesteps, tuple(np.flatnonzero(self.locals["dones"]).tolist())))
        return True


CASES = {
    "CMAES": (CMAES, "InvertedPendulum-v5", None, {"normalize_obs": True, "n_episodes": 2}),
    "MORE": (MORE, "InvertedPendulum-v5", None, {"normalize_obs": True, "common_random_numbers": False}),
    "PI2CMA": (PI2CMA, "InvertedPendulum-v5", None, {"n_episodes": 2}),
    "REPS-contextual": (REPS, None, ContextPointEnv, {"context": [1], "candidates_per_context": 3}),
}


def _train(case: str, evaluator):
    algo, env_id, env_fn, kwargs = CASES[case]
    env = env_id if env_id is not None else make_vec_env(env_fn, n_envs=3)
    model = algo(
        "LinearPolicy", env, n_envs=3, seed=5, population_size=12, sigma=0.5, population_evaluator=evaluator, **kwargs
    )
    recorder = Recorder()
    model.learn(3 * 12 * kwargs.get("n_episodes", 1) * 20, callback=recorder)
    return model, recorder


def _state(model, recorder):
    norm = model.obs_normalizer
    return {
        "actor": model.actor.get_vector(),
        "search": model.search.state_dict(),
        "normaliser": None if norm is None else (norm.moments[None].mean, norm.moments[None].var, norm.count),
        "timesteps": model.num_timesteps,
        "generations": model.n_generations,
        "episodes": [(ep["r"], ep["l"]) for ep in model.ep_info_buffer],
        "successes": list(model.ep_success_buffer),
        "callback calls": recorder.calls,
    }


def _differences(a, b, path="") -> list[str]:
    if isinstance(a, dict):
        return [d for k in a for d in _differences(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, (list, tuple)) and not (a and isinstance(a[0], (int, float))):
        if len(a) != len(b):
            return [f"{path}: {len(a)} entries against {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b, strict=True)) for d in _differences(x, y, f"{path}[{i}]")]
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return [] if np.array_equal(np.asarray(a), np.asarray(b)) else [path]
    return [] if a == b else [f"{path}: {a} against {b}"]


@pytest.mark.parametrize("case", list(CASES))
def test_ray_matches_local(case):
    """Parameters, search state, observation statistics, counters, the episodes' order and what every callback
    call saw: the same bits from 2 Ray workers (1 env each) as from the local 3-slot DummyVecEnv."""
    local = _state(*_train(case, None))
    with RayPopulationEvaluator(num_workers=2, env_fn=CASES[case][2]) as ev:
        remote = _state(*_train(case, ev))
    assert local["generations"] >= 3
    differ = _differences(local, remote)
    assert not differ, f"{case}: local and Ray differ in {differ[:8]}"


class KillingEvaluator(RayPopulationEvaluator):
    """Kills a worker for good right after the first chunk of the second generation went out to it."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.generation = 0
        self.killed = False
        self.replaced: list[float] = []

    def evaluate(self, generation, hooks):
        self.generation += 1
        out = super().evaluate(generation, hooks)
        self.replaced.append(self.stats["replaced_workers"])
        return out

    def _on_submit(self, chunk, worker):
        if self.generation == 2 and not self.killed:
            self.killed = True
            ray.kill(self._workers[worker], no_restart=True)


def test_killed_worker_mid_generation_same_result():
    local = _state(*_train("CMAES", None))
    with KillingEvaluator(num_workers=2) as ev:
        remote = _state(*_train("CMAES", ev))
    assert ev.killed and ev.replaced[:3] == [0, 1, 0]
    differ = _differences(local, remote)
    assert not differ, f"a killed worker changed {differ[:8]}"


def test_worker_process_crash_same_result(tmp_path):
    """The env's process dies mid-episode (once): the replacement plays the chunk again, the run is unchanged."""
    marker = str(tmp_path / "crashed")

    def run(evaluator):
        env = make_vec_env(functools.partial(CrashingPointEnv, marker), n_envs=3)
        model = CMAES("LinearPolicy", env, seed=5, population_size=8, sigma=0.5, population_evaluator=evaluator)
        model.learn(8 * 20 * 3)
        return model.actor.get_vector(), [(ep["r"], ep["l"]) for ep in model.ep_info_buffer], model.num_timesteps

    with RayPopulationEvaluator(num_workers=2, env_fn=functools.partial(CrashingPointEnv, marker)) as ev:
        remote = run(ev)
        assert os.path.exists(marker)
        assert ev.stats["replaced_workers_total"] >= 1
    local = run(None)  # (the marker exists: the local env does not crash)
    assert np.array_equal(local[0], remote[0]) and local[1:] == remote[1:]


def test_crash_every_time_raises_worker_lost_and_commits_nothing():
    env = make_vec_env(CrashingPointEnv, n_envs=2)
    with RayPopulationEvaluator(num_workers=2, env_fn=CrashingPointEnv, max_chunk_retries=1) as ev:
        model = CMAES("LinearPolicy", env, seed=5, population_size=4, sigma=0.5, population_evaluator=ev)
        before = model.actor.get_vector()
        with pytest.raises(WorkerLostError, match="nothing was committed"):
            model.learn(100)
    assert np.array_equal(model.actor.get_vector(), before) and model.n_generations == 0


def test_env_error_in_worker_is_the_local_error():
    """A NaN reward on a worker: the local error's type and text, and nothing committed."""
    make = functools.partial(PointEnv, nan_reward=True)

    def fail(evaluator):
        model = CMAES(
            "LinearPolicy", make_vec_env(make, n_envs=2), seed=0, population_size=4, population_evaluator=evaluator
        )
        before = model.actor.get_vector()
        with pytest.raises(ValueError) as info:
            model.learn(200)
        assert np.array_equal(model.actor.get_vector(), before)
        return info.value

    local = fail(None)
    with RayPopulationEvaluator(num_workers=2, env_fn=make) as ev:
        remote = fail(ev)
    assert type(remote) is type(local)
    lists = re.compile(r"\[[^\]]*\]")  # (a worker's slots are its own, and so are the values listed)
    assert lists.sub("[]", str(remote)) == lists.sub("[]", str(local))
    assert any("Ray worker" in note for note in getattr(remote, "__notes__", []))


def test_unpicklable_env_fn_refused_before_workers_start():
    lock = threading.Lock()

    def make():
        with lock:
            return PointEnv()

    with pytest.raises(ValueError, match=r"does not pickle.*module level"):
        RayPopulationEvaluator(env_fn=make)


def test_vec_env_without_env_source_refused():
    with RayPopulationEvaluator(num_workers=1) as ev:
        model = CMAES("LinearPolicy", make_vec_env(PointEnv, n_envs=2), population_size=4, population_evaluator=ev)
        with pytest.raises(ValueError, match="env_fn=make_env"):
            model.learn(100)


def test_more_workers_than_cpus_raises_not_hangs():
    with RayPopulationEvaluator(num_workers=3) as ev:
        model = CMAES("LinearPolicy", "InvertedPendulum-v5", n_envs=2, population_size=4, population_evaluator=ev)
        with pytest.raises(ValueError, match=r"3 workers x 1.0 CPUs = 3.0 CPUs.*cpus_per_worker"):
            model.learn(100)


def test_missing_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(ImportError, match=r"pip install 'sb3-policysearch\[ray\]'"):
        RayPopulationEvaluator()


def test_import_does_not_import_ray():
    code = "import sys, sb3_policysearch, sb3_policysearch.distributed; print('ray' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_ray_vec_env_matches_dummy():
    """PPO on a RayVecEnv (2 actors, 2 envs each) learns the same parameters as on a DummyVecEnv of the same envs,
    and the VecEnv calls answer as DummyVecEnv's do."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_policysearch.distributed import RayVecEnv

    fns = [functools.partial(PointEnv, horizon=15 + i) for i in range(4)]

    def train(venv):
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu")
        model.learn(256)
        return th.nn.utils.parameters_to_vector(model.policy.parameters()).detach().numpy()

    dummy = DummyVecEnv(fns)
    remote = RayVecEnv(fns, envs_per_actor=2, cpus_per_actor=0.5)
    try:
        assert np.array_equal(train(dummy), train(remote))
        remote.seed(7), dummy.seed(7)
        obs = remote.reset()
        assert np.array_equal(obs, dummy.reset()) and obs.flags.writeable
        obs[0] = 1.0  # (the engine writes reset observations into its copy)
        actions = np.ones((4, 2), np.float32)
        for _ in range(16):  # past the first episode's end: auto-reset and terminal_observation
            o1, r1, d1, i1 = remote.step(actions)
            o2, r2, d2, i2 = dummy.step(actions)
            assert np.array_equal(o1, o2) and np.array_equal(r1, r2) and r1.dtype == r2.dtype
            assert np.array_equal(d1, d2) and [sorted(i) for i in i1] == [sorted(i) for i in i2]
        assert any("terminal_observation" in info for info in i1)
        assert remote.get_attr("horizon") == [15, 16, 17, 18]
        remote.set_attr("horizon", 5, indices=[1, 2])
        assert remote.get_attr("horizon", indices=[0, 1, 2, 3]) == [15, 5, 5, 18]
        assert remote.env_method("reset", seed=3, indices=[2])[0][0].tolist() == PointEnv().reset(seed=3)[0].tolist()
        assert remote.env_is_wrapped(Monitor) == [False] * 4
        assert remote.get_attr("horizon", indices=[3, 0]) == dummy.get_attr("horizon", indices=[3, 0]) == [18, 15]
        t_before = remote.get_attr("t")
        with pytest.raises(ValueError, match="ascending"):
            remote.step_subset(actions, [2, 0])
        assert remote.get_attr("t") == t_before  # (refused before anything stepped)
    finally:
        remote.close()


class BrokenEnv(PointEnv):
    def __init__(self):
        raise OSError("no simulator here")


def test_ray_vec_env_that_cannot_build_its_envs_releases_its_actors():
    from sb3_policysearch.distributed import RayVecEnv

    with pytest.raises(RuntimeError, match=r"(?s)failed to build its envs.*no simulator here"):
        RayVecEnv([PointEnv, BrokenEnv], envs_per_actor=1)
    venv = RayVecEnv([PointEnv] * 2)  # (the failed one's CPUs came back)
    venv.close()


def test_episodic_on_ray_vec_env_steps_subsets():
    """The local evaluator on a RayVecEnv: the DummyVecEnv run's parameters, and the envs execute exactly the steps
    counted (only the playing slots step)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_policysearch.distributed import RayVecEnv
    from tests.envs import VariedLengthEnv

    fns = [lambda: Monitor(VariedLengthEnv()) for _ in range(3)]

    def train(venv):
        model = CMAES("LinearPolicy", venv, seed=3, population_size=7, sigma=0.5)
        model.learn(300)
        return model.actor.get_vector(), model.num_timesteps, sum(venv.get_attr("n_steps"))

    local = train(DummyVecEnv(fns))
    remote_env = RayVecEnv(fns, envs_per_actor=2)
    try:
        remote = train(remote_env)
    finally:
        remote_env.close()
    assert np.array_equal(local[0], remote[0]) and local[1] == remote[1]
    assert remote[2] == remote[1]  # executed == counted


def test_dead_env_actor_error_names_slots():
    from sb3_policysearch.distributed import RayVecEnv

    venv = RayVecEnv([PointEnv] * 4, envs_per_actor=2, cpus_per_actor=0.5)
    try:
        venv.reset()
        ray.kill(venv.actors[1], no_restart=True)
        for _ in range(200):  # (a kill takes effect asynchronously)
            try:
                ray.get(venv.actors[1].spaces.remote(), timeout=5)
            except ray.exceptions.RayActorError:
                break
            time.sleep(0.05)
        with pytest.raises(RuntimeError, match=r"died \(slots \[0, 1, 2, 3\]\).*make a new RayVecEnv"):
            venv.step(np.zeros((4, 2), np.float32))
        with pytest.raises(RuntimeError, match=r"died \(slots \[2, 3\]\)"):
            venv.get_attr("horizon", indices=[2, 3])
    finally:
        venv.close()


def test_zoo_population_evaluator_flag_and_yaml(tmp_path, monkeypatch):
    """The zoo takes the evaluator from the YAML key and from --population-evaluator (which wins); config.yml keeps
    the plain value, the saved model holds no evaluator, and an unknown argument names the allowed ones."""
    import zipfile

    from sb3_policysearch.distributed.evaluator import RayPopulationEvaluator as Evaluator
    from sb3_policysearch.zoo import train_main

    played: list[int] = []
    original = Evaluator.evaluate

    def counting(self, generation, hooks):
        played.append(self.num_workers)
        return original(self, generation, hooks)

    monkeypatch.setattr(Evaluator, "evaluate", counting)
    entry = "InvertedPendulum-v5:\n  policy: LinearPolicy\n  n_timesteps: 400\n  n_envs: 2\n  population_size: 4\n"

    def train(config: str, *extra: str) -> pathlib.Path:
        conf = tmp_path / "cem.yml"
        conf.write_text(config)
        logs = tmp_path / f"logs{len(list(tmp_path.iterdir()))}"
        common = ["--algo", "cem", "--env", "InvertedPendulum-v5", "-conf", str(conf), "-f", str(logs)]
        train_main([*common, "--seed", "0", "--eval-freq", "-1", "--verbose", "0", *extra])
        return logs / "cem" / "InvertedPendulum-v5_1"

    run = train(entry + "  population_evaluator:\n    ray:\n      num_workers: 2\n      cpus_per_worker: 0.5\n")
    assert played and set(played) == {2}
    saved = (run / "InvertedPendulum-v5" / "config.yml").read_text()
    assert "population_evaluator" in saved and "num_workers" in saved
    with zipfile.ZipFile(run / "InvertedPendulum-v5.zip") as archive:
        assert "population_evaluator" not in archive.read("data").decode()
    played.clear()
    train(entry + "  population_evaluator: local\n", "--population-evaluator", "ray:1")
    assert played and set(played) == {1}
    played.clear()
    train(entry, "--population-evaluator=local")
    assert not played
    with pytest.raises(
        ValueError, match="unknown RayPopulationEvaluator arguments \\['workers'\\]; allowed: num_workers"
    ):
        train(entry + "  population_evaluator:\n    ray:\n      workers: 2\n")
