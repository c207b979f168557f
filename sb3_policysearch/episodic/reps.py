"""Episodic REPS as an SB3 algorithm."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_policysearch.episodic.base import EpisodicAlgorithm

__all__ = ["REPS"]


class REPS(EpisodicAlgorithm):
    """Episodic relative entropy policy search in the parameter space of an SB3 policy (update:
    :class:`sb3_policysearch.search.REPSOptimizer`).

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial search standard deviation.
    :param population_size: candidates per generation.
    :param epsilon: KL bound per update.
    :param entropy_loss: bound on the entropy loss per update (None: none).
    :param n_reuse: earlier generations whose samples are reused with importance weights.
    :param diagonal: diagonal instead of full covariance (None: diagonal above
        :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` parameters, e.g. a 64x64 ``MlpPolicy``).
    :param kwargs: ``context="desired_goal"`` (or a function of the observations) makes it contextual REPS
        (:class:`~sb3_policysearch.search.ContextualREPSOptimizer`; ``n_reuse`` and ``diagonal`` do not apply);
        further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_name = "reps"
    contextual_optimizer_name = "contextual_reps"

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        epsilon: float = 0.5,
        entropy_loss: float | None = 0.1,
        n_reuse: int = 2,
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
            search_kwargs=dict(epsilon=epsilon, entropy_loss=entropy_loss, n_reuse=n_reuse, diagonal=diagonal),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
