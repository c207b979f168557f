"""xNES and SNES as SB3 algorithms."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch import search
from sb3_policysearch.episodic.base import EpisodicAlgorithm

__all__ = ["SNES", "XNES"]


class XNES(EpisodicAlgorithm):
    """Exponential natural evolution strategies in the parameter space of an SB3 policy (update:
    :class:`sb3_policysearch.search.XNESOptimizer`).

    Its step sizes ``eta_mu``, ``eta_sigma``, ``eta_b`` may also be SB3 schedules of the progress
    remaining (a function of 1 -> 0 over ``learn``), evaluated before each generation.

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial step size.
    :param population_size: candidates per generation.
    :param eta_mu: mean learning rate.
    :param eta_sigma: step-size learning rate (None: ``3 (3 + ln d) / (5 d sqrt(d))``; diagonal:
        ``(3 + ln d) / (5 sqrt(d))``).
    :param eta_b: shape learning rate (None: as ``eta_sigma``).
    :param diagonal: diagonal shape ``B`` (SNES's update in xNES's parametrisation), for large policies; None
        (default): diagonal above :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` (500) parameters,
        with a notice (a full ``B`` costs ``O(d^3)`` per generation). The resolved form is saved with the model.
    :param init_policy: an SB3 policy or algorithm to start from.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments.
    """

    optimizer_class = search.XNESOptimizer
    schedulable = ("eta_mu", "eta_sigma", "eta_b")

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        eta_mu: float | Schedule = 1.0,
        eta_sigma: float | Schedule | None = None,
        eta_b: float | Schedule | None = None,
        diagonal: bool | None = None,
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
            _search_hyperparameters=dict(eta_mu=eta_mu, eta_sigma=eta_sigma, eta_b=eta_b, diagonal=diagonal),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )


class SNES(EpisodicAlgorithm):
    """Separable natural evolution strategies (a diagonal Gaussian, ``O(d)`` per candidate: for large policies;
    update: :class:`sb3_policysearch.search.SNESOptimizer`).

    Its step sizes ``eta_mu``, ``eta_sigma`` may also be SB3 schedules of the progress
    remaining (a function of 1 -> 0 over ``learn``), evaluated before each generation.

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial standard deviation.
    :param population_size: candidates per generation.
    :param eta_mu: mean learning rate.
    :param eta_sigma: step-size learning rate (None: ``(3 + ln d) / (5 sqrt(d))``).
    :param init_policy: an SB3 policy or algorithm to start from.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments.
    """

    optimizer_class = search.SNESOptimizer
    schedulable = ("eta_mu", "eta_sigma")

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        eta_mu: float | Schedule = 1.0,
        eta_sigma: float | Schedule | None = None,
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
            _search_hyperparameters=dict(eta_mu=eta_mu, eta_sigma=eta_sigma),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
