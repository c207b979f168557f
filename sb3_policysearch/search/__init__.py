"""Search-distribution optimizers with an ask/tell interface (no environments, no SB3).

Returns are **maximised** everywhere in this package::

    from sb3_policysearch import search
    opt = search.make("cem", 10, sigma=0.5, seed=0)
    for _ in range(100):
        x = opt.ask()
        opt.tell(x, -np.sum(x**2, axis=1))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from sb3_policysearch.search.base import AskTellOptimizer, SearchOptimizer, default_population_size
from sb3_policysearch.search.cem import CEMOptimizer
from sb3_policysearch.search.cmaes import CMAESOptimizer
from sb3_policysearch.search.contextual import ContextualSearchOptimizer
from sb3_policysearch.search.contextual_more import ContextualMOREOptimizer
from sb3_policysearch.search.contextual_reps import ContextualREPSOptimizer
from sb3_policysearch.search.gaussian import (
    ContextualGaussian,
    DiagGaussian,
    Gaussian,
    constant_context_features,
    default_context_features,
    quadratic_context_features,
)
from sb3_policysearch.search.more import MOREOptimizer
from sb3_policysearch.search.nes import SNESOptimizer, XNESOptimizer
from sb3_policysearch.search.pgpe import PGPEOptimizer
from sb3_policysearch.search.pi2 import PI2CMAOptimizer
from sb3_policysearch.search.reps import REPSOptimizer
from sb3_policysearch.search.rwr import RWROptimizer
from sb3_policysearch.search.trcmaes import TRCMAESOptimizer

__all__ = [
    "REGISTRY",
    "AskTellOptimizer",
    "CEMOptimizer",
    "CMAESOptimizer",
    "ContextualGaussian",
    "ContextualMOREOptimizer",
    "ContextualREPSOptimizer",
    "ContextualSearchOptimizer",
    "DiagGaussian",
    "Gaussian",
    "MOREOptimizer",
    "PGPEOptimizer",
    "PI2CMAOptimizer",
    "REPSOptimizer",
    "RWROptimizer",
    "SNESOptimizer",
    "SearchOptimizer",
    "TRCMAESOptimizer",
    "XNESOptimizer",
    "constant_context_features",
    "default_context_features",
    "default_population_size",
    "make",
    "quadratic_context_features",
    "register",
]

#: every optimizer by its ``name``: :class:`SearchOptimizer` and :class:`ContextualSearchOptimizer` subclasses, both
#: :class:`AskTellOptimizer`
REGISTRY: dict[str, type[AskTellOptimizer[Any]]] = {}

_Optimizer = TypeVar("_Optimizer", bound="type[AskTellOptimizer[Any]]")


def register(cls: _Optimizer) -> _Optimizer:
    """Add an optimizer class to the registry under ``cls.name``.

    :param cls: an :class:`AskTellOptimizer` subclass (a :class:`SearchOptimizer` or a contextual optimizer)
        with a non-empty ``name``.
    :return: the class, unchanged (usable as a decorator).
    """
    if not cls.name:
        raise ValueError(f"{cls.__name__} has no name")
    REGISTRY[cls.name] = cls
    return cls


for _cls in (
    CEMOptimizer,
    PGPEOptimizer,
    REPSOptimizer,
    RWROptimizer,
    MOREOptimizer,
    ContextualREPSOptimizer,
    ContextualMOREOptimizer,
    CMAESOptimizer,
    TRCMAESOptimizer,
    XNESOptimizer,
    SNESOptimizer,
    PI2CMAOptimizer,
):
    register(_cls)


def make(
    name: str,
    dim: int,
    *,
    mean: np.ndarray | None = None,
    sigma: float = 1.0,
    seed: int | None = None,
    **hyperparams: Any,
) -> AskTellOptimizer[Any]:
    """Create a registered optimizer by name (contextual ones also need ``context_dim=``).

    :param name: registry name (``"cem"``, ``"pgpe"``, ...), case-insensitive.
    :param dim: search dimension.
    :param mean: initial mean (default zeros).
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param hyperparams: optimizer-specific hyperparameters.
    :return: the optimizer (a :class:`SearchOptimizer` or a :class:`ContextualSearchOptimizer`, both
        :class:`AskTellOptimizer`).
    """
    key = name.lower()
    if key not in REGISTRY:
        raise ValueError(f"unknown optimizer {name!r}; available: {sorted(REGISTRY)}")
    factory: Callable[..., AskTellOptimizer[Any]] = REGISTRY[key]  # (constructors differ beyond these arguments)
    return factory(dim, mean=mean, sigma=sigma, seed=seed, **hyperparams)
