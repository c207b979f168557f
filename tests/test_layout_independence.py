"""Results do not depend on how jobs are laid out over env slots (issue 19): a candidate plays the same actions
in any slot at any ``n_envs``, the observation statistics merge per job in job order, and so a seeded run gives
the same parameters with 2 env slots as with 5. A distributed evaluator, which spreads the jobs over workers,
rests on this."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

from sb3_policysearch import CEM, CMAES, MORE, PI2CMA, REPS
from sb3_policysearch.common.normalization import ObsNormalizer
from sb3_policysearch.episodic.actor import BatchedActor
from tests.envs import ContextPointEnv

POLICIES = {
    "fast-tanh": ("MlpPolicy", {"net_arch": [37, 19], "activation_fn": nn.Tanh}, "Pendulum-v1"),
    "fast-elu": ("MlpPolicy", {"net_arch": [37, 19], "activation_fn": nn.ELU}, "Pendulum-v1"),
    "vmap-gelu": ("MlpPolicy", {"net_arch": [37, 19], "activation_fn": nn.GELU}, "Pendulum-v1"),
    "dmp": ("DMPPolicy", {"n_basis": 5}, "ViaPointReaching-v0"),
}


@pytest.mark.parametrize("name", list(POLICIES))
def test_batched_actor_is_slot_independent(name):
    """One candidate's actions are the same bits at every slot position, for every number of slots."""
    policy, kwargs, env_id = POLICIES[name]
    model = CEM(policy, env_id, n_envs=1, policy_kwargs=kwargs, seed=0, population_size=4)
    obs_shape = model.observation_space.shape
    batched_kind = BatchedActor(model.actor, 1)
    assert (batched_kind.stateful is not None) == (name == "dmp")
    assert batched_kind.uses_fast_path == name.startswith("fast")
    rng = np.random.default_rng(0)
    dim = model.actor.dim
    theta = rng.normal(0.0, 0.5, dim).astype(np.float32)
    obs_seq = rng.normal(0.0, 1.0, (6, *obs_shape)).astype(np.float32)
    reference = None
    mismatches = []
    for n in (1, 2, 3, 5, 8, 16):
        for position in range(n):
            batched = BatchedActor(model.actor, n)
            others = rng.normal(0.0, 0.5, (n, dim)).astype(np.float32)
            others[position] = theta
            batched.set_all(others)
            actions = []
            for step, o in enumerate(obs_seq):
                if step == 0:
                    for slot in range(n):
                        batched.begin_episode(slot)
                obs = rng.normal(0.0, 1.0, (n, *obs_shape)).astype(np.float32)
                obs[position] = o
                actions.append(batched.act(obs)[position].copy())
            actions = np.stack(actions)
            if reference is None:
                reference = actions
            elif not np.array_equal(actions, reference):
                mismatches.append((n, position, float(np.abs(actions - reference).max())))
    if name.startswith("vmap"):
        # torch's batched kernels round by the row's memory alignment: float32 rounding, never another slot's
        # parameters (the vmap path is the one exception to bitwise layout independence, docs/distributed.md)
        assert max((m[2] for m in mismatches), default=0.0) <= 1e-6 * max(1.0, float(np.abs(reference).max()))
    else:
        assert not mismatches, f"{len(mismatches)} (n_slots, position) cases differ from slot 0 of 1: {mismatches[:5]}"


def test_pending_moments_merge_in_job_order():
    """Per-job sums merge sorted by job id: the statistics are the same bits whatever the slots and the order in
    which jobs arrive (as from remote workers)."""
    space = spaces.Box(-np.inf, np.inf, (4,), np.float32)
    rng = np.random.default_rng(1)
    jobs = [rng.normal(3.0, 2.0, (int(rng.integers(1, 30)), 4)).astype(np.float32) for _ in range(9)]

    def played(n_slots: int, queue: list[int]) -> ObsNormalizer:
        """The jobs of ``queue`` dealt to slots as the evaluator deals them: the next job goes to the slot that
        frees first."""
        norm = ObsNormalizer(space)
        slot_job, slot_t, next_job = [-1] * n_slots, [0] * n_slots, 0
        for slot in range(min(n_slots, len(queue))):
            slot_job[slot], next_job = queue[next_job], next_job + 1
        while any(j >= 0 for j in slot_job):
            batch = np.zeros((n_slots, 4), np.float32)
            mask = np.array([j >= 0 for j in slot_job])
            for slot, j in enumerate(slot_job):
                if j >= 0:
                    batch[slot] = jobs[j][slot_t[slot]]
            norm.accumulate(batch, None if mask.all() else mask)
            for slot, j in enumerate(slot_job):
                if j < 0:
                    continue
                slot_t[slot] += 1
                if slot_t[slot] == len(jobs[j]):
                    norm.close_rows([slot], [j])
                    slot_t[slot] = 0
                    slot_job[slot] = queue[next_job] if next_job < len(queue) else -1
                    next_job += 1
        return norm

    every = list(range(len(jobs)))
    reference = played(1, every)
    reference.commit()
    expected = np.concatenate(jobs).astype(np.float64)
    np.testing.assert_allclose(reference.moments[None].mean, expected.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(reference.moments[None].var, expected.var(axis=0), rtol=1e-10)
    mean, var = reference.moments[None].mean, reference.moments[None].var
    for n_slots in (2, 3, 4):
        norm = played(n_slots, every)
        norm.commit()
        assert np.array_equal(norm.moments[None].mean, mean) and np.array_equal(norm.moments[None].var, var)
    # remote workers: each plays some jobs on its own copy; the driver merges their pending jobs in any order
    parts = [played(2, every[0::2]).pending_jobs(), played(3, every[1::2]).pending_jobs()]
    for order in ([0, 1], [1, 0]):
        driver = ObsNormalizer(space)
        for i in order:
            driver.add_pending_jobs(parts[i])
        driver.commit()
        assert np.array_equal(driver.moments[None].mean, mean) and np.array_equal(driver.moments[None].var, var)
        assert driver.count == reference.count == sum(len(j) for j in jobs)
    with pytest.raises(ValueError, match="do not fit"):
        ObsNormalizer(spaces.Box(-1, 1, (3,), np.float32)).add_pending_jobs(parts[0])


def _venv(n_envs: int, env_id: str) -> DummyVecEnv:
    if env_id == "context-point":
        return DummyVecEnv([lambda: Monitor(ContextPointEnv()) for _ in range(n_envs)])
    return make_vec_env(env_id, n_envs=n_envs, seed=0)


CASES = {
    "CMAES-normalized": (CMAES, "Pendulum-v1", {"normalize_obs": True, "n_episodes": 2}),
    "MORE": (MORE, "Pendulum-v1", {"normalize_obs": True, "common_random_numbers": False}),
    "PI2CMA-per-step": (PI2CMA, "Pendulum-v1", {"n_episodes": 2}),
    "REPS-contextual": (REPS, "context-point", {"context": [1], "candidates_per_context": 3}),
    "CEM-Mlp-ELU": (
        CEM,
        "Pendulum-v1",
        {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": [16], "activation_fn": nn.ELU}, "normalize_obs": True},
    ),
}


def _run(case: str, n_envs: int):
    algo, env_id, kwargs = CASES[case]
    kwargs = dict(kwargs)
    policy = kwargs.pop("policy", "LinearPolicy")
    th.manual_seed(0)
    model = algo(policy, _venv(n_envs, env_id), seed=4, population_size=12, sigma=0.5, **kwargs)
    model.learn(12 * 200 * kwargs.get("n_episodes", 1) * 3)
    returns = [(ep["r"], ep["l"]) for ep in model.ep_info_buffer]
    norm = model.obs_normalizer
    stats = None if norm is None else (norm.moments[None].mean.copy(), norm.moments[None].var.copy(), norm.count)
    search = model.search.state_dict()
    return model.actor.get_vector(), sorted(returns), stats, search, model.num_timesteps, model.n_generations


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    return a == b


@pytest.mark.parametrize("case", list(CASES))
def test_results_do_not_depend_on_n_envs(case):
    """2 env slots and 5: the same parameters, search state, observation statistics and episode returns."""
    two, five = _run(case, 2), _run(case, 5)
    names = ["actor vector", "episode (return, length)", "normaliser", "search state", "timesteps", "generations"]
    differ = [name for name, a, b in zip(names, two, five, strict=True) if not _same(a, b)]
    assert not differ, f"{case}: {differ} differ between n_envs=2 and n_envs=5"
    assert two[5] >= 3  # generations played


BLUEPRINT_CASES = {
    "LinearPolicy": ("LinearPolicy", "InvertedPendulum-v5", {}),
    "MlpPolicy": ("MlpPolicy", "Pendulum-v1", {"net_arch": [8, 8]}),
    "DMPPolicy": ("DMPPolicy", "ViaPointReaching-v0", {"n_basis": 4}),
    "ProMPPolicy": ("ProMPPolicy", "ViaPointReaching-v0", {"n_basis": 4}),
    "GoalErrorPolicy": ("GoalErrorPolicy", "FetchReachDense-v4", {}),
}


@pytest.mark.parametrize("name", list(BLUEPRINT_CASES))
def test_policy_blueprint_rebuilds_the_same_actor(name):
    """What a remote worker rebuilds from the policy's constructor parameters and state (SB3's save/load contract)
    plays the same actions as the driver's policy."""
    from sb3_policysearch.distributed.worker import PolicyBlueprint

    policy, env_id, kwargs = BLUEPRINT_CASES[name]
    model = CEM(policy, env_id, n_envs=2, policy_kwargs=kwargs, seed=0, population_size=4)
    model.set_actor_vector(model.actor.get_vector() + np.random.default_rng(0).normal(0, 0.3, model.actor.dim))
    rebuilt, actor = PolicyBlueprint.of(model.policy, model.actor).build()
    assert type(rebuilt) is type(model.policy) and actor.names == model.actor.names
    assert np.array_equal(actor.get_vector(), model.actor.get_vector())
    obs = model.env.reset()
    here, there = BatchedActor(model.actor, 2), BatchedActor(actor, 2)
    for batched in (here, there):
        batched.set_all(np.tile(model.actor.get_vector(), (2, 1)))
        batched.begin_episode(0), batched.begin_episode(1)
    for _ in range(3):
        a = here.act(obs)
        assert np.array_equal(a, there.act(obs))
        obs, *_ = model.env.step(a)


def test_workers_are_rebuilt_when_the_fixed_state_changes():
    """The state outside the searched vector (a primitive's goal with learn_goal=False) is part of the workers'
    key: changing it rebuilds them; a new search vector does not."""
    import torch as th

    from sb3_policysearch.distributed.evaluator import _fixed_state_digest

    model = CEM("DMPPolicy", "ViaPointReaching-v0", n_envs=2, policy_kwargs={"learn_goal": False}, seed=0)
    before = _fixed_state_digest(model.policy, model.actor)
    model.set_actor_vector(model.actor.get_vector() + 0.5)
    assert _fixed_state_digest(model.policy, model.actor) == before
    fixed = [name for name in model.policy.state_dict() if name not in set(model.actor.names)]
    assert fixed, "a DMP without a learned goal keeps its goal outside the search vector"
    with th.no_grad():
        model.policy.state_dict()[fixed[0]].add_(1.0)
    assert _fixed_state_digest(model.policy, model.actor) != before


def test_idle_slots_never_raise_for_stale_candidates():
    """A slot left idle (fewer jobs than slots, as in a worker's last chunk) holds no earlier candidate: one that
    overflowed the policy made NaN actions there, and a false SearchDivergedError."""
    from sb3_policysearch.episodic.evaluation import PopulationEvaluator

    model = CEM("MlpPolicy", "Pendulum-v1", n_envs=2, policy_kwargs={"net_arch": [8]}, seed=0, normalize_obs=False)
    batched = BatchedActor(model.actor, 2)
    batched.set_slot(1, np.full(model.actor.dim, np.nan))  # (garbage an earlier generation could leave)
    evaluator = PopulationEvaluator(
        model.env,
        batched,
        n_episodes=1,
        normalizer=None,
        episodes=[],
        successes=None,
        start_time=0,
        describe_search=lambda: "",
        count_steps=lambda n: None,
        on_step=lambda step: True,
    )
    theta = model.actor.get_vector()[None]
    result = evaluator.evaluate(theta.copy(), model.env.reset(), np.array([5]))
    assert result is not None and np.isfinite(result.returns).all()
