"""Episodic REPS as an SB3 algorithm."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch import search
from sb3_policysearch.episodic.base import EpisodicAlgorithm

__all__ = ["REPS"]


class REPS(EpisodicAlgorithm):
    """Episodic relative entropy policy search in the parameter space of an SB3 policy (update:
    :class:`sb3_policysearch.search.REPSOptimizer`).

    Its step size ``epsilon`` may also be an SB3 schedule of the progress
    remaining (a function of 1 -> 0 over ``learn``), evaluated before each generation.

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial search standard deviation.
    :param population_size: candidates per generation.
    :param epsilon: KL bound per update (a number, or an SB3 schedule of the progress remaining).
    :param entropy_loss: bound on the entropy loss per update (None: none).
    :param n_reuse: earlier generations whose samples are reused with importance weights.
    :param diagonal: diagonal instead of full covariance (None: diagonal above
        :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` parameters, e.g. a 64x64 ``MlpPolicy``).
    :param ridge: contextual REPS only: ridge penalty of the weighted regression of the gain ``M``.
    :param value_features: contextual REPS only: features of the context value baseline ``V(c)`` (``"auto"``,
        ``"linear"`` or ``"quadratic"``, see :class:`~sb3_policysearch.search.ContextualREPSOptimizer`).
    :param kwargs: ``context="desired_goal"`` (or a function of the observations) makes it contextual REPS
        (:class:`~sb3_policysearch.search.ContextualREPSOptimizer`, full covariance: ``diagonal=True`` is
        refused there, as ``ridge`` and ``value_features`` are without a context);
        further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_class = search.REPSOptimizer
    schedulable = ("epsilon",)
    contextual_optimizer_class = search.ContextualREPSOptimizer

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        epsilon: float | Schedule = 0.5,
        entropy_loss: float | None = 0.1,
        n_reuse: int = 2,
        diagonal: bool | None = None,
        ridge: float = 1.0,
        value_features: str = "auto",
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
                epsilon=epsilon,
                entropy_loss=entropy_loss,
                n_reuse=n_reuse,
                diagonal=diagonal,
                ridge=ridge,
                value_features=value_features,
            ),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
