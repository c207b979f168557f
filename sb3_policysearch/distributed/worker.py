"""A Ray worker of the population evaluator: its own env copies and its own copy of the policy; it plays the job
ranges it is sent with the local evaluator's code and sends back what each job gave.

The class is plain Python (Ray wraps it at spawn time, :mod:`sb3_policysearch.distributed.evaluator`), so this
module imports without Ray.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import VecEnv

from sb3_policysearch.common.episode_buffer import check_observations
from sb3_policysearch.common.normalization import ObsNormalizer
from sb3_policysearch.envs import ensure_registered
from sb3_policysearch.episodic.actor import ActorParameters, BatchedActor
from sb3_policysearch.episodic.contexts import batch_of_one
from sb3_policysearch.episodic.evaluation import UNCHANGED, PopulationEvaluator
from sb3_policysearch.episodic.replay import ChunkResult
from sb3_policysearch.version import __version__

__all__ = ["EvaluatorWorker", "GenerationShared", "PolicyBlueprint", "WorkerInfo", "build_versions"]


@dataclass(frozen=True)
class PolicyBlueprint:
    """How a worker rebuilds the driver's policy: SB3's own contract (``BasePolicy.save``/``load``), the class, its
    constructor arguments and its CPU state.

    :param policy_class: the policy class.
    :param kwargs: ``policy._get_constructor_parameters()`` (spaces, architecture, horizon).
    :param state: the policy's ``state_dict`` on the CPU.
    :param names: the searched parameters' names (checked against the rebuilt policy's).
    :param vector: the driver's actor vector at the time (checked too: the rebuild must hold the same bits).
    """

    policy_class: type[BasePolicy]
    kwargs: dict[str, Any]
    state: dict[str, th.Tensor]
    names: list[str]
    vector: np.ndarray

    @classmethod
    def of(cls, policy: BasePolicy, actor: ActorParameters) -> PolicyBlueprint:
        """The blueprint of a policy.

        :param policy: the driver's policy.
        :param actor: its searched parameters.
        :return: the blueprint.
        """
        state = {k: v.detach().to("cpu").clone() for k, v in policy.state_dict().items()}
        return cls(type(policy), policy._get_constructor_parameters(), state, list(actor.names), actor.get_vector())

    def build(self) -> tuple[BasePolicy, ActorParameters]:
        """Rebuild the policy on the CPU, in evaluation mode.

        :return: the policy and its searched parameters.
        :raises ValueError: when the rebuilt policy's searched parameters are not the driver's.
        """
        policy = self.policy_class(**self.kwargs)
        policy.load_state_dict(self.state)
        policy.set_training_mode(False)
        actor = ActorParameters(policy)
        if list(actor.names) != self.names or not np.array_equal(actor.get_vector(), self.vector):
            raise ValueError(
                f"{self.policy_class.__name__} rebuilt from its constructor parameters and state does not hold the "
                f"driver's searched parameters ({len(actor.names)} tensors against {len(self.names)}): this policy "
                "cannot be evaluated on Ray workers (use the local evaluator)"
            )
        return policy, actor


@dataclass(frozen=True)
class GenerationShared:
    """What every chunk of one generation shares (put once into Ray's object store).

    :param thetas: the generation's candidates ``(n, dim)``.
    :param normalizer: the frozen observation normaliser (no pending sums), or None.
    :param search: one line on the search's state, for error messages.
    """

    thetas: np.ndarray
    normalizer: ObsNormalizer | None
    search: str


def build_versions() -> dict[str, str]:
    """The versions that decide the bits of a result: numpy's and torch's builds, and this package's.

    :return: name -> version.
    """
    return {"numpy": np.__version__, "torch": th.__version__, "sb3_policysearch": __version__}


@dataclass(frozen=True)
class WorkerInfo:
    """A worker's versions and machine, checked by the driver: bitwise-equal results need the same builds.

    :param versions: numpy, torch and sb3-policysearch versions.
    :param machine: ``platform.machine()``.
    :param n_slots: its env slots.
    """

    versions: dict[str, str]
    machine: str
    n_slots: int


class EvaluatorWorker:
    """One worker: ``n_slots`` env copies in a ``DummyVecEnv`` and a copy of the policy.

    :param blueprint: the policy to rebuild.
    :param env_source: a registered env id, or a function that makes one env.
    :param n_slots: env copies.
    :param max_episode_steps: the engine's episode step cap (None: the env's time limit).
    :param threads: torch threads.
    """

    def __init__(
        self,
        blueprint: PolicyBlueprint,
        env_source: str | Callable[[], Any],
        n_slots: int,
        max_episode_steps: int | None,
        threads: int = 1,
    ):
        th.set_num_threads(max(1, int(threads)))
        if isinstance(env_source, str):
            ensure_registered(env_source)
        self.env: VecEnv = BaseAlgorithm._wrap_env(make_vec_env(env_source, n_envs=n_slots), verbose=0)
        self.policy, self.actor = blueprint.build()
        self.batched = BatchedActor(self.actor, n_slots)
        self.max_episode_steps = max_episode_steps
        self.obs = self.env.reset()
        self._evaluator = self._make_evaluator(None)

    def _make_evaluator(self, normalizer: ObsNormalizer | None) -> PopulationEvaluator:
        return PopulationEvaluator(
            self.env,
            self.batched,
            n_episodes=1,
            normalizer=normalizer,
            episodes=[],
            successes=None,
            start_time=time.time_ns(),
            describe_search=lambda: "",
            count_steps=lambda n: None,
            on_step=lambda step: True,
            record_step_rewards=True,
            max_episode_steps=self.max_episode_steps,
            keep_final_infos=True,
        )

    def info(self) -> WorkerInfo:
        """The worker's versions and machine (and a sign that it started).

        :return: its info.
        """
        return WorkerInfo(build_versions(), platform.machine(), self.env.num_envs)

    def first_observations(self, seeds: list[int]) -> list[Any]:
        """The first observation after a reset with each seed (the contexts of a contextual search).

        :param seeds: reset seeds.
        :return: the observations, as the VecEnv's wrappers hand them on.
        """
        out = []
        for seed in seeds:
            first = self._evaluator.reset_slot(0, int(seed))
            check_observations(batch_of_one(first), slots=[0], note=UNCHANGED)
            out.append(first)
        return out

    def play(self, shared: GenerationShared, jobs: np.ndarray, job_cand: np.ndarray, seeds: np.ndarray) -> ChunkResult:
        """Play a chunk of jobs, in order.

        :param shared: the generation's candidates and frozen normaliser.
        :param jobs: the job ids ``(m,)``.
        :param job_cand: each job's candidate (a row of ``shared.thetas``).
        :param seeds: each job's reset seed.
        :return: what the jobs gave.
        """
        start = time.perf_counter()
        normalizer = None if shared.normalizer is None else shared.normalizer.frozen()
        evaluator = self._make_evaluator(normalizer)
        evaluator.describe_search = lambda: shared.search
        thetas = np.array(shared.thetas, copy=True)
        results = evaluator.play(thetas, np.asarray(job_cand), np.asarray(seeds), self.obs, None, np.asarray(jobs))
        assert results is not None  # (on_step never stops a worker)
        self.obs = results.last_obs
        results.last_obs = None
        moments = None if normalizer is None else normalizer.pending_jobs()
        return ChunkResult(np.asarray(jobs), results, moments, time.perf_counter() - start)
