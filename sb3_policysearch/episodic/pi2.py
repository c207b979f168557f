"""PI2-CMA as an SB3 algorithm."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch import search
from sb3_policysearch.episodic.base import EpisodicAlgorithm

__all__ = ["PI2CMA"]


class PI2CMA(EpisodicAlgorithm):
    """PI2-CMA in the parameter space of an SB3 policy (update: :class:`sb3_policysearch.search.PI2CMAOptimizer`).

    Its step size ``cov_learning_rate`` may also be an SB3 schedule of the progress
    remaining (a function of 1 -> 0 over ``learn``), evaluated before each generation.

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial standard deviation.
    :param population_size: candidates per generation (default ``max(10, 4 + floor(3 ln d))``, rounded up to a
        multiple of the env slots).
    :param h: eliteness of the cost weighting.
    :param cov_learning_rate: low-pass filter of the covariance update.
    :param min_std: lower bound on the standard deviation along every eigenvector.
    :param diagonal: diagonal covariance (None: above :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM`
        parameters).
    :param per_time_step: weight the candidates per time step by their cost-to-go (PI2's per-step form, from each
        episode's reward sequence); ``False``: by the episode's total cost only.
    :param per_basis: with a policy that says when its parameters act (``parameter_activations``: the movement
        primitives), average each parameter's per-step updates with its activation (PI2's per-basis form, Stulp &
        Sigaud 2012); ``False``: every parameter at every step.
    :param init_policy: an SB3 policy or algorithm to start from.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_class = search.PI2CMAOptimizer
    schedulable = ("cov_learning_rate",)

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        h: float = 10.0,
        cov_learning_rate: float | Schedule = 0.2,
        min_std: float = 0.0,
        diagonal: bool | None = None,
        per_time_step: bool = True,
        per_basis: bool = True,
        init_policy: BasePolicy | BaseAlgorithm | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        self.record_step_rewards = bool(per_time_step)
        self.per_basis = bool(per_basis)
        super().__init__(
            policy,
            env,
            sigma=sigma,
            population_size=population_size,
            init_policy=init_policy,
            _search_hyperparameters=dict(h=h, cov_learning_rate=cov_learning_rate, min_std=min_std, diagonal=diagonal),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )

    def _step_reward_extras(self, step_rewards: np.ndarray) -> dict[str, Any]:
        """The policy's parameter activations over the generation's steps (PI2's per-basis form), when it has
        them and ``per_basis``.

        :param step_rewards: the generation's per-step rewards ``(n, T)``.
        :return: ``{"activations": (dim, T)}`` or nothing.
        """
        activations = getattr(self.policy, "parameter_activations", None)
        if not self.per_basis or not callable(activations):
            return {}
        matrix = activations(step_rewards.shape[1])
        return {} if matrix is None else {"activations": matrix}
