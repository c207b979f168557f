"""CEM as an SB3 algorithm."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch import search
from sb3_policysearch.episodic.base import EpisodicAlgorithm

__all__ = ["CEM"]


class CEM(EpisodicAlgorithm):
    """Cross-entropy method in the parameter space of an SB3 policy (update:
    :class:`sb3_policysearch.search.CEMOptimizer`).

    Its step size ``smoothing`` may also be an SB3 schedule of the progress
    remaining (a function of 1 -> 0 over ``learn``), evaluated before each generation.

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial search standard deviation.
    :param population_size: candidates per generation.
    :param elite_fraction: fraction of candidates the Gaussian is refitted to.
    :param diagonal: diagonal instead of full covariance (None: diagonal above
        :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` parameters, e.g. a 64x64 ``MlpPolicy``).
    :param smoothing: weight kept on the previous distribution.
    :param extra_noise: decaying extra variance, in units of ``sigma^2``.
    :param noise_decay: per-generation decay of the extra noise.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_class = search.CEMOptimizer
    schedulable = ("smoothing",)

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        elite_fraction: float = 0.25,
        diagonal: bool | None = None,
        smoothing: float | Schedule = 0.0,
        extra_noise: float = 0.3,
        noise_decay: float = 0.98,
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
                elite_fraction=elite_fraction,
                diagonal=diagonal,
                smoothing=smoothing,
                extra_noise=extra_noise,
                noise_decay=noise_decay,
            ),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
