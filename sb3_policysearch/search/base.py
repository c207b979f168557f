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
from sb3_policysearch.search.linalg import bound_std
from sb3_policysearch.search.utils import check_returns, check_thetas, returns_are_flat

__all__ = [
    "FULL_COVARIANCE_MAX_DIM",
    "SearchOptimizer",
    "StepSizeControl",
    "default_population_size",
    "resolve_diagonal",
    "stop_criteria",
]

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


def stop_criteria(
    mean: np.ndarray,
    factor: np.ndarray,
    initial_std: float,
    flat_generations: int,
    control: StepSizeControl,
) -> list[str]:
    """The generic termination criteria of a Gaussian search distribution (pycma's names).

    * ``"nonfinite"``: the mean or the covariance factor holds NaN or inf;
    * ``"tolx"``: the largest marginal standard deviation is below ``control.tol_x``;
    * ``"tolupsigma"``: the largest marginal standard deviation grew more than ``control.tol_up_sigma`` times its
      start (pycma's ``tolupsigma``: creeping, the distribution widens with no progress);
    * ``"flatfitness"``: the last ``control.tol_flat_fitness`` generations each had all returns equal.

    :param mean: the mean (or the contextual gain ``M``).
    :param factor: lower Cholesky factor ``(d, d)`` or standard deviations ``(d,)``.
    :param initial_std: the standard deviation at the start.
    :param flat_generations: consecutive flat generations up to now.
    :param control: the tolerances.
    :return: the names of the criteria met (empty while the search can go on).
    """
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(factor))):
        return ["nonfinite"]
    reasons = []
    marginal = np.abs(factor) if factor.ndim == 1 else np.sqrt(np.sum(factor**2, axis=1))
    if float(np.max(marginal)) < control.tol_x:
        reasons.append("tolx")
    if float(np.max(marginal)) > control.tol_up_sigma * initial_std:  # (marginals: O(d^2), no decomposition)
        reasons.append("tolupsigma")
    if flat_generations >= control.tol_flat_fitness:
        reasons.append("flatfitness")
    return reasons


class StepSizeControl:
    """Tolerances of :meth:`SearchOptimizer.stop` and the step-size safety bounds every optimizer of this package
    keeps (class attributes; set them on an instance to change them for one optimizer).

    **Stop criteria** (reported by ``stop()``, acted on by the caller: the SB3 engine warns or restarts):

    :ivar tol_x: ``"tolx"`` when the largest marginal standard deviation is below it (pycma's default, ``1e-11``).
    :ivar tol_up_sigma: ``"tolupsigma"`` when the largest marginal standard deviation exceeds this factor times its
        start (``1e4``; pycma's ``tolupsigma`` check with ``sigma0`` as the reference).
    :ivar tol_flat_fitness: ``"flatfitness"`` after this many consecutive generations whose returns were all equal
        (``10``; pycma's ``tolflatfitness`` counts generations whose best and 75th-percentile values tie).

    **Safety bounds** (enforced after every update, whatever the returns said): the standard deviation along every
    principal axis stays in ``[min_std_ratio, max_std_ratio] * sigma0`` and the covariance's condition number at most
    ``max_condition``; axes outside are clamped, the axes themselves are kept.

    :ivar min_std_ratio: lower bound relative to the initial standard deviation (``1e-12``).
    :ivar max_std_ratio: upper bound relative to the initial standard deviation (``1e6``, far above ``tolupsigma``).
    :ivar max_condition: largest condition number of the covariance (``1e14``, pycma's ``tolconditioncov``).
    """

    tol_x: float = 1e-11
    tol_up_sigma: float = 1e4
    tol_flat_fitness: int = 10
    min_std_ratio: float = 1e-12
    max_std_ratio: float = 1e6
    max_condition: float = 1e14


class SearchOptimizer(ABC, StepSizeControl):
    """Base class: a Gaussian search distribution with ask/tell updates.

    **Returns that say nothing.** A generation whose returns are all equal
    (:func:`~sb3_policysearch.search.utils.returns_are_flat`) ranks no candidate above another: :meth:`tell` then
    keeps the distribution (and every other state) unchanged, counts the generation in ``flat_generations`` and
    reports ``flat=1`` (``skip_flat_generations``; a subclass may set it False and handle such generations
    itself). After each update the step size is kept inside the bounds of :class:`StepSizeControl`, and
    :meth:`stop` names the termination criteria met.

    :param dim: dimension of the search space.
    :param mean: initial mean (default zeros).
    :param sigma: initial standard deviation (isotropic).
    :param seed: seed of the optimizer's random generator.
    :param population_size: candidates per ``ask()`` (default: algorithm specific).
    :param diagonal: keep a diagonal covariance instead of a full one; None (default): diagonal above
        :data:`FULL_COVARIANCE_MAX_DIM` dimensions (:func:`resolve_diagonal`). The resolved value is saved.
    """

    name: ClassVar[str] = ""
    #: attributes (hyperparameters and scalar state) that :meth:`state_dict` saves besides the distribution
    state_attributes: ClassVar[tuple[str, ...]] = ()
    #: keep the distribution when a generation's returns are all equal (see the class docstring)
    skip_flat_generations: ClassVar[bool] = True

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        diagonal: bool | None = None,
    ):
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if not np.isfinite(sigma) or sigma <= 0:
            raise ValueError(f"sigma must be positive and finite, got {sigma}")
        self.dim = int(dim)
        mean_arr = np.zeros(self.dim) if mean is None else np.asarray(mean, dtype=np.float64).reshape(-1)
        if mean_arr.shape[0] != self.dim:
            raise ValueError(f"mean has length {mean_arr.shape[0]}, expected dim={self.dim}")
        self.diagonal = resolve_diagonal(self.dim, diagonal, type(self).__name__)
        self.initial_std = float(sigma)
        #: consecutive generations whose returns were all equal
        self.flat_generations = 0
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
        if self.skip_flat_generations and self._is_flat(returns):  # no information: keep the distribution
            self.flat_generations += 1
            stats: dict[str, float] = {"flat": 1.0}
        else:
            self.flat_generations = 0
            stats = self._update(thetas, returns)
            stats["flat"] = 0.0
            stats["std_clamped"] = float(self._bound_step_size())
        self.generation += 1
        stats.update(
            kl=self.dist.kl(old),
            entropy=self.dist.entropy(),
            mean_return=float(np.mean(returns)),
            max_return=float(np.max(returns)),
            std=float(np.mean(self.dist.std)),  # (marginals: no d x d matrix for a diagonal one)
        )
        return stats

    def stop(self) -> list[str]:
        """Termination criteria met by the current state: ``"nonfinite"``, ``"tolx"``, ``"tolupsigma"``,
        ``"flatfitness"`` (:func:`stop_criteria`, tolerances of :class:`StepSizeControl`); empty while the search can
        go on. Nothing stops by itself: the caller decides (the SB3 engine logs, warns or restarts).

        :return: the names of the criteria met.
        """
        factor = self.dist.std if isinstance(self.dist, DiagGaussian) else self.dist.chol
        return stop_criteria(self.dist.mean, factor, self.initial_std, self.flat_generations, self)

    def _is_flat(self, returns: np.ndarray) -> bool:
        """Whether the generation says nothing (all returns equal); subclasses with more signal override it."""
        return returns_are_flat(returns)

    def _bound_step_size(self) -> bool:
        """Clamp the standard deviation along every principal axis into the bounds of :class:`StepSizeControl`.

        :return: whether anything was clamped.
        """
        lo, hi = self.min_std_ratio * self.initial_std, self.max_std_ratio * self.initial_std
        if isinstance(self.dist, DiagGaussian):
            new, _ = bound_std(self.dist.std, lo, hi, self.max_condition)
            if new is not None:
                self.dist = DiagGaussian(self.dist.mean, new)
        else:
            new, _ = bound_std(self.dist.chol, lo, hi, self.max_condition)
            if new is not None:
                self.dist = Gaussian(self.dist.mean, chol=new)
        return new is not None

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
            "initial_std": self.initial_std,
            "flat_generations": self.flat_generations,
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
        self.initial_std = float(state.get("initial_std", self.initial_std))
        self.flat_generations = int(state.get("flat_generations", 0))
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
