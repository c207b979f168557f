"""The ask/tell interface that every search-distribution optimizer implements.

``ask()`` draws a population of parameter vectors from the search distribution, ``tell()`` takes their
returns (to be **maximised**) and updates the distribution: the lecture's explore -> evaluate -> update loop.
"""

from __future__ import annotations

import copy
import warnings
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.utils import check_returns, check_thetas

__all__ = ["FULL_COVARIANCE_MAX_DIM", "SearchOptimizer", "default_population_size", "resolve_diagonal"]

#: above this dimension the optimizers keep a diagonal (separable) covariance unless told otherwise: a full one
#: costs O(d^2) memory and O(d^3) per generation, and needs about d samples per generation to be estimated
FULL_COVARIANCE_MAX_DIM = 500


def default_population_size(dim: int) -> int:
    """``4 + floor(3 ln d)``, the CMA-ES default population (Hansen).

    :param dim: search dimension.
    :return: population size.
    """
    return 4 + int(np.floor(3.0 * np.log(max(dim, 1))))


def resolve_diagonal(dim: int, requested: bool | None, owner: str) -> bool:
    """The covariance form an optimizer uses: ``requested`` when given, else diagonal above
    :data:`FULL_COVARIANCE_MAX_DIM` dimensions (with a one-line notice), full below.

    :param dim: search dimension.
    :param requested: ``True`` (diagonal), ``False`` (full) or ``None`` (choose by ``dim``).
    :param owner: the optimizer's name, for the notice.
    :return: whether the covariance is diagonal.
    """
    if requested is not None:
        return bool(requested)
    if int(dim) <= FULL_COVARIANCE_MAX_DIM:
        return False
    warnings.warn(
        f"{owner}: {dim} search dimensions > {FULL_COVARIANCE_MAX_DIM}, using a diagonal covariance (a full one "
        "costs O(d^3) per generation); pass diagonal=False / separable=False to force it",
        stacklevel=3,
    )
    return True


class SearchOptimizer(ABC):
    """Base class: a Gaussian search distribution with ask/tell updates.

    :param dim: dimension of the search space.
    :param mean: initial mean (default zeros).
    :param sigma: initial standard deviation (isotropic).
    :param seed: seed of the optimizer's random generator.
    :param population_size: candidates per ``ask()`` (default: algorithm specific).
    :param diagonal: keep a diagonal covariance instead of a full one.
    """

    name: ClassVar[str] = ""
    #: attributes (hyperparameters and scalar state) that :meth:`state_dict` saves besides the distribution
    state_attributes: ClassVar[tuple[str, ...]] = ()

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        diagonal: bool = False,
    ):
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if not np.isfinite(sigma) or sigma <= 0:
            raise ValueError(f"sigma must be positive and finite, got {sigma}")
        self.dim = int(dim)
        mean_arr = np.zeros(self.dim) if mean is None else np.asarray(mean, dtype=np.float64).reshape(-1)
        if mean_arr.shape[0] != self.dim:
            raise ValueError(f"mean has length {mean_arr.shape[0]}, expected dim={self.dim}")
        self.diagonal = bool(diagonal)
        self.dist: Gaussian | DiagGaussian = (
            DiagGaussian(mean_arr, sigma) if self.diagonal else Gaussian(mean_arr, chol=sigma * np.eye(self.dim))
        )
        self.population_size = int(population_size or self.default_population_size(self.dim))
        if self.population_size < 2:
            raise ValueError(f"population_size must be >= 2, got {self.population_size}")
        self.rng = np.random.default_rng(seed)
        self.generation = 0

    # ------------------------------------------------------------------ interface
    @staticmethod
    def default_population_size(dim: int) -> int:
        """Default number of candidates per generation.

        :param dim: search dimension.
        :return: population size.
        """
        return default_population_size(dim)

    @property
    def mean(self) -> np.ndarray:
        """Mean of the search distribution (a copy)."""
        return self.dist.mean.copy()

    @property
    def cov(self) -> np.ndarray:
        """Covariance of the search distribution."""
        return self.dist.cov

    def set_mean(self, mean: np.ndarray) -> None:
        """Move the search distribution to ``mean`` (covariance and all other state unchanged).

        :param mean: new mean ``(dim,)``.
        """
        arr = np.asarray(mean, dtype=np.float64).reshape(-1)
        if arr.shape[0] != self.dim or not np.all(np.isfinite(arr)):
            raise ValueError(f"mean must be a finite vector of length {self.dim}, got shape {arr.shape}")
        self.dist.mean = arr.copy()

    def ask(self, n: int | None = None) -> np.ndarray:
        """Sample a population from the search distribution.

        :param n: number of candidates (default ``population_size``).
        :return: candidates ``(n, dim)``.
        """
        return self.dist.sample(self._n(n), self.rng)

    def tell(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None = None) -> dict[str, float]:
        """Update the search distribution from evaluated candidates.

        :param thetas: the candidates ``(n, dim)``, as returned by :meth:`ask`.
        :param returns: their returns ``(n,)``; larger is better.
        :param contexts: per-candidate contexts, for contextual optimizers only.
        :return: statistics of the update (``kl``, ``entropy``, ``mean_return``, ``max_return``, ...).
        """
        if contexts is not None:
            raise ValueError(f"{type(self).__name__} is not contextual: call tell() without contexts")
        thetas = check_thetas(thetas, self.dim)
        returns = check_returns(returns, thetas.shape[0])
        old = self.dist.copy()
        stats = self._update(thetas, returns)
        self.generation += 1
        stats.update(
            kl=self.dist.kl(old),
            entropy=self.dist.entropy(),
            mean_return=float(np.mean(returns)),
            max_return=float(np.max(returns)),
            std=float(np.mean(np.sqrt(np.diag(self.dist.cov)))),
        )
        return stats

    @abstractmethod
    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        """Set ``self.dist`` to the updated distribution; return extra statistics."""

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Complete state (distribution, generation, RNG, hyperparameters), deep-copied.

        :return: a dict of numpy arrays and plain Python values.
        """
        state: dict[str, Any] = {
            "name": self.name,
            "dim": self.dim,
            "generation": self.generation,
            "population_size": self.population_size,
            "diagonal": self.diagonal,
            "mean": self.dist.mean.copy(),
            "factor": (self.dist.std if isinstance(self.dist, DiagGaussian) else self.dist.chol).copy(),
            "rng": copy.deepcopy(self.rng.bit_generator.state),
        }
        state.update(copy.deepcopy(self._extra_state()))
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict`.

        :param state: the state.
        :raises ValueError: when it belongs to another optimizer or dimension.
        """
        if state.get("name") != self.name or int(state.get("dim", -1)) != self.dim:
            raise ValueError(
                f"state of optimizer {state.get('name')!r} with dim {state.get('dim')} cannot be loaded into "
                f"{self.name!r} with dim {self.dim}"
            )
        state = copy.deepcopy(state)
        self.generation = int(state["generation"])
        self.population_size = int(state["population_size"])
        self.diagonal = bool(state["diagonal"])
        mean, factor = (
            np.asarray(state["mean"], dtype=np.float64),
            np.asarray(state["factor"], dtype=np.float64),
        )
        self.dist = DiagGaussian(mean, factor) if self.diagonal else Gaussian(mean, chol=factor)
        self.rng.bit_generator.state = state["rng"]
        self._load_extra_state(state)

    def _extra_state(self) -> dict[str, Any]:
        return {key: getattr(self, key) for key in self.state_attributes}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        for key in self.state_attributes:
            setattr(self, key, state[key])

    # ------------------------------------------------------------------ helpers
    def _n(self, n: int | None) -> int:
        n = self.population_size if n is None else int(n)
        if n < 2:
            raise ValueError(f"ask() needs n >= 2 candidates, got {n}")
        return n

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dim={self.dim}, population_size={self.population_size})"
