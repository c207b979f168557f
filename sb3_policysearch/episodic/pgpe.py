"""PGPE as an SB3 algorithm."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_policysearch.episodic.base import EpisodicAlgorithm
from sb3_policysearch.search.utils import ReturnTransform

__all__ = ["PGPE"]


def _constant(name: str, value: float | Callable[[float], float]) -> float:
    """A step size given as a number or as a constant schedule (what rl-zoo makes of a config's ``learning_rate``)."""
    if not callable(value):
        return float(value)
    start, end = float(value(1.0)), float(value(0.0))
    if start != end:
        raise ValueError(
            f"PGPE's {name} is the search distribution's step size, a number; got a schedule going from {start} to "
            f"{end}: give a number (in an rl-zoo config: {name}: {start})"
        )
    return start


class PGPE(EpisodicAlgorithm):
    """Policy gradients with parameter-based exploration in the parameter space of an SB3 policy (update:
    :class:`sb3_policysearch.search.PGPEOptimizer`).

    :param policy: policy alias or class (see :class:`EpisodicAlgorithm`).
    :param env: env, VecEnv or env id.
    :param sigma: initial search standard deviation.
    :param population_size: candidates per generation (even with symmetric sampling).
    :param learning_rate: mean step size, in units of the exploration noise.
    :param sigma_learning_rate: step size of ``log sigma``.
    :param max_log_std_change: bound on the per-generation change of ``log sigma``.
    :param symmetric: symmetric (antithetic) sampling.
    :param return_transform: ``"normalize"``, ``"rank"`` or ``"none"``.
    :param kwargs: further :class:`EpisodicAlgorithm` arguments (``n_episodes``, ``normalize_obs``, ``seed``...).
    """

    optimizer_name = "pgpe"

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        sigma: float = 0.5,
        population_size: int | None = None,
        learning_rate: float | Callable[[float], float] = 1.0,
        sigma_learning_rate: float | Callable[[float], float] = 0.2,
        max_log_std_change: float = 0.2,
        symmetric: bool = True,
        return_transform: ReturnTransform = "normalize",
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
            search_kwargs=dict(
                learning_rate=_constant("learning_rate", learning_rate),
                sigma_learning_rate=_constant("sigma_learning_rate", sigma_learning_rate),
                max_log_std_change=max_log_std_change,
                symmetric=symmetric,
                return_transform=return_transform,
            ),
            device=device,
            _init_setup_model=_init_setup_model,
            **kwargs,
        )
