"""CMA-ES and trust-region CMA-ES as SB3 algorithms."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch import search
from sb3_policysearch.episodic.base import EpisodicAlgorithm

__all__ = ["CMAES", "TRCMAES"]


class CMAES(EpisodicAlgorithm):
    """CMA-ES in the parameter space of an SB3 policy (update: :class:`sb3_policysearch.search.CMAESOptimizer`).

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial step size.
    :param population_size: ``lambda`` (default ``4 + floor(3 ln d)``, rounded up to a multiple of the env slots).
    :param active: active covariance update (negative weights for the worse half).
    :param separable: diagonal covariance (sep-CMA-ES), for large policies; None (default): diagonal above
        :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` (500) parameters, with a notice (a full
        covariance costs ``O(d^3)`` per generation). The resolved form is saved with the model.
    :param restarts: IPOP restarts with a doubled population when CMA-ES's termination criteria fire.
    :param init_policy: an SB3 policy or algorithm to start from.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_class = search.CMAESOptimizer
    schedulable = ()

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        active: bool = True,
        separable: bool | None = None,
        restarts: bool = False,
        init_policy: BasePolicy | BaseAlgorithm | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        super().__init__(
            policy,
            env,
            sigma=sigma,
            population_size=population_size,
            init_policy=init_policy,
            _search_hyperparameters=dict(active=active, separable=separable, restarts=restarts),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )


class TRCMAES(EpisodicAlgorithm):
    """Trust-region CMA-ES in the parameter space of an SB3 policy: CMA-ES's mean, shape and step-size updates as
    weighted maximum likelihood, each under its own KL bound (update: :class:`sb3_policysearch.search.
    TRCMAESOptimizer`).

    Its step sizes ``epsilon_mean``, ``epsilon_cov``, ``epsilon_sigma`` may also be SB3 schedules of the progress
    remaining (a function of 1 -> 0 over ``learn``), evaluated before each generation.

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial step size.
    :param population_size: ``lambda`` (default ``4 + floor(3 ln d)``, rounded up to a multiple of the env slots).
    :param epsilon_mean: KL bound of the mean (default: ``bound_scale`` times the KL of CMA-ES's own mean step
        under random selection).
    :param epsilon_cov: KL bound of the covariance shape (default: ``bound_scale`` times the KL of CMA-ES's own
        covariance step under random selection).
    :param epsilon_sigma: KL bound of the step size (default: ``bound_scale`` times the KL of CMA-ES's step-size
        step on a typical path).
    :param bound_scale: multiplier of the default bounds (4; 1 for noisy returns).
    :param active: active covariance update (negative weights for the worse half).
    :param separable: diagonal covariance, for large policies; None (default): diagonal above
        :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` (500) parameters, with a notice. The
        resolved form is saved with the model.
    :param restarts: IPOP restarts with a doubled population when CMA-ES's termination criteria fire.
    :param init_policy: an SB3 policy or algorithm to start from.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_class = search.TRCMAESOptimizer
    schedulable = ("epsilon_mean", "epsilon_cov", "epsilon_sigma")

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        epsilon_mean: float | Schedule | None = None,
        epsilon_cov: float | Schedule | None = None,
        epsilon_sigma: float | Schedule | None = None,
        bound_scale: float = 4.0,
        active: bool = True,
        separable: bool | None = None,
        restarts: bool = False,
        init_policy: BasePolicy | BaseAlgorithm | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        super().__init__(
            policy,
            env,
            sigma=sigma,
            population_size=population_size,
            init_policy=init_policy,
            _search_hyperparameters=dict(
                epsilon_mean=epsilon_mean,
                epsilon_cov=epsilon_cov,
                epsilon_sigma=epsilon_sigma,
                bound_scale=bound_scale,
                active=active,
                separable=separable,
                restarts=restarts,
            ),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
