"""PGPE as an SB3 algorithm."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch import search
from sb3_policysearch.episodic.base import EpisodicAlgorithm
from sb3_policysearch.search.utils import ReturnTransform

__all__ = ["PGPE"]


class PGPE(EpisodicAlgorithm):
    """Policy gradients with parameter-based exploration in the parameter space of an SB3 policy (update:
    :class:`sb3_policysearch.search.PGPEOptimizer`).

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial search standard deviation.
    :param population_size: candidates per generation (even with symmetric sampling).
    :param learning_rate: mean step size, in units of the exploration noise (a number, or an SB3 schedule of the
        progress remaining, e.g. ``LinearSchedule(1.0, 0.1, 1.0)``).
    :param sigma_learning_rate: step size of ``log sigma`` (a number or a schedule).
    :param max_log_std_change: bound on the per-generation change of ``log sigma``.
    :param symmetric: symmetric (antithetic) sampling.
    :param return_transform: ``"normalize"``, ``"rank"`` or ``"none"``.
    :param min_sigma: floor of every per-parameter standard deviation.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_class = search.PGPEOptimizer
    schedulable = ("learning_rate", "sigma_learning_rate")

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        learning_rate: float | Schedule = 1.0,
        sigma_learning_rate: float | Schedule = 0.2,
        max_log_std_change: float = 0.2,
        symmetric: bool = True,
        return_transform: ReturnTransform = "normalize",
        min_sigma: float = 1e-12,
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
                learning_rate=learning_rate,
                sigma_learning_rate=sigma_learning_rate,
                max_log_std_change=max_log_std_change,
                symmetric=symmetric,
                return_transform=return_transform,
                min_sigma=min_sigma,
            ),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
