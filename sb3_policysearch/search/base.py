"""The ask/tell interface that every search-distribution optimizer implements.

``ask()`` draws a population of parameter vectors from the search distribution, ``tell()`` takes their
returns (to be **maximised**) and updates the distribution: the lecture's explore -> evaluate -> update loop.

One abstract base, :class:`AskTellOptimizer` (the role of pycma's ``OOOptimizer`` and of evosax's strategy base),
holds what every optimizer shares: the checks and statistics of ``tell``, the handling of generations whose returns
say nothing, the step-size bounds, ``stop()``, the best candidate seen so far and the state round trip.
:class:`SearchOptimizer` (``N(mu, Sigma)``) and
:class:`~sb3_policysearch.search.contextual.ContextualSearchOptimizer` (``N(M phi(c), Sigma)``) extend it with
their distribution.
"""

from __future__ import annotations

import copy
import warnings
from abc import ABC, abstractmethod
from typing import Any, ClassVar, Generic, Protocol, TypeVar

import numpy as np

from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.linalg import bound_std
from sb3_policysearch.search.utils import check_returns, check_thetas, returns_are_flat

__all__ = [
    "FULL_COVARIANCE_MAX_DIM",
    "AskTellOptimizer",
    "SearchDistribution",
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
    """Tolerances of :meth:`AskTellOptimizer.stop` and the step-size safety bounds every optimizer of this package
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


_D = TypeVar("_D", bound="SearchDistribution")


class SearchDistribution(Protocol):
    """What :class:`AskTellOptimizer` needs of a search distribution (:class:`~.gaussian.Gaussian`,
    :class:`~.gaussian.DiagGaussian`, :class:`~.gaussian.ContextualGaussian`)."""

    @property
    def dim(self) -> int:
        """Dimension of the search space."""

    @property
    def std(self) -> np.ndarray:
        """Marginal standard deviations ``(d,)``."""

    @property
    def factor(self) -> np.ndarray:
        """Covariance factor: lower Cholesky factor ``(d, d)`` or standard deviations ``(d,)``."""

    @property
    def cov(self) -> np.ndarray:
        """Covariance ``(d, d)``."""

    def with_factor(self: _D, factor: np.ndarray) -> _D:
        """The same distribution with another covariance factor."""

    def copy(self: _D) -> _D:
        """A copy."""

    def entropy(self) -> float:
        """Differential entropy in nats."""


class AskTellOptimizer(ABC, StepSizeControl, Generic[_D]):
    """Abstract base of every optimizer of this package: a search distribution ``dist`` with ask/tell updates.

    **tell.** :meth:`tell` checks the candidates, returns (and contexts), records the best candidate seen so far,
    updates the distribution (:meth:`_update_distribution`, the subclass's rule), keeps the step size inside the
    bounds of :class:`StepSizeControl` and returns the statistics every optimizer reports: ``kl`` (from the old
    to the new distribution), ``entropy``, ``mean_return``, ``max_return``, ``best_return`` (the best return told
    so far), ``std`` (mean marginal standard deviation, without a ``d x d`` matrix), ``flat`` and ``std_clamped``.

    **Returns that say nothing.** A generation whose returns are all equal
    (:func:`~sb3_policysearch.search.utils.returns_are_flat`) ranks no candidate above another: :meth:`tell` then
    keeps the distribution (and every other state) unchanged, counts the generation in ``flat_generations`` and
    reports ``flat=1`` (``skip_flat_generations``; a subclass may set it False and handle such generations
    itself).

    **Best so far and stop.** :attr:`best_theta`, :attr:`best_return` (and :attr:`best_context` for contextual
    optimizers) hold the best candidate told so far (the first one on ties), as pycma's ``best``;
    :meth:`stop` names the termination criteria met. :meth:`state_dict` saves the best so far (states written
    before it existed load with none).

    :param dim: dimension of the search space.
    :param sigma: initial standard deviation.
    :param seed: seed of the optimizer's random generator.
    """

    name: ClassVar[str] = ""
    #: whether ``ask`` and ``tell`` take contexts
    contextual: ClassVar[bool] = False
    #: attributes (hyperparameters and scalar state) that :meth:`state_dict` saves besides the distribution
    state_attributes: ClassVar[tuple[str, ...]] = ()
    #: keep the distribution when a generation's returns are all equal (see the class docstring)
    skip_flat_generations: ClassVar[bool] = True
    #: dimension of the context (0: not contextual)
    context_dim: int = 0
    dist: _D
    population_size: int

    def __init__(self, dim: int, *, sigma: float, seed: int | None):
        if int(dim) < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        if not np.isfinite(sigma) or sigma <= 0:
            raise ValueError(f"sigma must be positive and finite, got {sigma}")
        self.dim = int(dim)
        self.initial_std = float(sigma)
        #: consecutive generations whose returns were all equal
        self.flat_generations = 0
        self.rng = np.random.default_rng(seed)
        self.generation = 0
        self._best_theta: np.ndarray | None = None
        self._best_return: float | None = None
        self._best_context: np.ndarray | None = None

    def _set_population_size(self, population_size: int | None, default: int) -> None:
        self.population_size = int(population_size or default)
        if self.population_size < 2:
            raise ValueError(f"population_size must be >= 2, got {self.population_size}")

    # ------------------------------------------------------------------ interface
    @property
    def cov(self) -> np.ndarray:
        """Covariance of the search distribution (a ``(d, d)`` matrix, also for a diagonal one: use
        ``dist.std`` there)."""
        return self.dist.cov

    @property
    def best_theta(self) -> np.ndarray | None:
        """The best candidate told so far (a copy; None before the first ``tell``)."""
        return None if self._best_theta is None else self._best_theta.copy()

    @property
    def best_return(self) -> float | None:
        """The return of :attr:`best_theta` (None before the first ``tell``)."""
        return self._best_return

    @property
    def best_context(self) -> np.ndarray | None:
        """The context :attr:`best_theta` was played in (contextual optimizers; None otherwise)."""
        return None if self._best_context is None else self._best_context.copy()

    def set_mean(self, mean: np.ndarray) -> None:
        """Move the search distribution to ``mean`` (covariance and all other state unchanged; contextual: the
        mean for every context, ``M = [mean, 0, ..., 0]``).

        :param mean: new mean ``(dim,)``.
        """
        arr = np.asarray(mean, dtype=np.float64).reshape(-1)
        if arr.shape[0] != self.dim or not np.all(np.isfinite(arr)):
            raise ValueError(f"mean must be a finite vector of length {self.dim}, got shape {arr.shape}")
        self._set_location(arr)

    @abstractmethod
    def mean_for(self, contexts: np.ndarray) -> np.ndarray:
        """The search mean for each context (the same for all when not contextual).

        :param contexts: contexts ``(n, k)``.
        :return: means ``(n, dim)``.
        """

    def ask(self, n: int | None = None, contexts: np.ndarray | None = None) -> np.ndarray:
        """Sample candidates from the search distribution.

        :param n: number of candidates (default ``population_size``; contextual: the number of contexts decides).
        :param contexts: one context per candidate ``(n, k)`` (contextual optimizers only).
        :return: candidates ``(n, dim)``.
        """
        return self._sample(n, self._check_contexts(contexts, None, "ask"))

    def tell(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None = None) -> dict[str, float]:
        """Update the search distribution from evaluated candidates.

        :param thetas: the candidates ``(n, dim)``, as returned by :meth:`ask`.
        :param returns: their returns ``(n,)``; larger is better.
        :param contexts: the contexts the candidates were drawn for ``(n, k)`` (contextual optimizers only).
        :return: statistics of the update (``kl``, ``entropy``, ``mean_return``, ``max_return``, ``best_return``,
            ``std``, ...; contextual: ``kl`` is the expected KL over the given contexts).
        """
        thetas = check_thetas(thetas, self.dim)
        returns = check_returns(returns, thetas.shape[0])
        contexts = self._check_contexts(contexts, thetas.shape[0], "tell")
        old = self.dist.copy()
        self._record_best(thetas, returns, contexts)
        self._observe(thetas, returns, contexts)
        if self.skip_flat_generations and self._is_flat(returns):  # no information: keep the distribution
            self.flat_generations += 1
            stats: dict[str, float] = {"flat": 1.0}
        else:
            self.flat_generations = 0
            stats = self._update_distribution(thetas, returns, contexts)
            stats["flat"] = 0.0
            stats["std_clamped"] = float(self._bound_step_size())
        self.generation += 1
        stats.update(
            kl=self._kl_from(old, contexts),
            entropy=self.dist.entropy(),
            mean_return=float(np.mean(returns)),
            max_return=float(np.max(returns)),
            std=float(np.mean(self.dist.std)),  # (marginals: no d x d matrix for a diagonal one)
        )
        assert self._best_return is not None  # (recorded above)
        stats["best_return"] = self._best_return
        return stats

    def stop(self) -> list[str]:
        """Termination criteria met by the current state: ``"nonfinite"``, ``"tolx"``, ``"tolupsigma"``,
        ``"flatfitness"`` (:func:`stop_criteria`, tolerances of :class:`StepSizeControl`); empty while the search can
        go on. Nothing stops by itself: the caller decides (the SB3 engine logs, warns or restarts).

        :return: the names of the criteria met.
        """
        return stop_criteria(self._location(), self.dist.factor, self.initial_std, self.flat_generations, self)

    def _record_best(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None) -> None:
        """Keep the best candidate told so far (the first of the generation's best on ties; an earlier one wins a
        tie with a later generation)."""
        i = int(np.argmax(returns))
        if self._best_return is None or float(returns[i]) > self._best_return:
            self._best_theta, self._best_return = thetas[i].copy(), float(returns[i])
            self._best_context = None if contexts is None else contexts[i].copy()

    def _observe(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None) -> None:
        """Record what every told generation carries, flat or not (contextual: the context moments)."""

    def _is_flat(self, returns: np.ndarray) -> bool:
        """Whether the generation says nothing (all returns equal); subclasses with more signal override it."""
        return returns_are_flat(returns)

    def _bound_step_size(self) -> bool:
        """Clamp the standard deviation along every principal axis into the bounds of :class:`StepSizeControl`.

        :return: whether anything was clamped.
        """
        lo, hi = self.min_std_ratio * self.initial_std, self.max_std_ratio * self.initial_std
        new, _ = bound_std(self.dist.factor, lo, hi, self.max_condition)
        if new is not None:
            self.dist = self.dist.with_factor(new)
        return new is not None

    @abstractmethod
    def _update_distribution(
        self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None
    ) -> dict[str, float]:
        """Set ``self.dist`` to the updated distribution; return extra statistics."""

    @abstractmethod
    def _check_contexts(self, contexts: np.ndarray | None, n: int | None, method: str) -> np.ndarray | None:
        """The validated contexts (None for a non-contextual optimizer, which refuses them)."""

    @abstractmethod
    def _sample(self, n: int | None, contexts: np.ndarray | None) -> np.ndarray:
        """Draw candidates (see :meth:`ask`)."""

    @abstractmethod
    def _kl_from(self, old: _D, contexts: np.ndarray | None) -> float:
        """``KL(dist || old)`` (expected over the contexts when contextual)."""

    @abstractmethod
    def _location(self) -> np.ndarray:
        """The mean (or the contextual gain ``M``), for :meth:`stop`."""

    @abstractmethod
    def _set_location(self, mean: np.ndarray) -> None:
        """Move the distribution to a checked mean (see :meth:`set_mean`)."""

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Complete state (distribution, generation, RNG, best so far, hyperparameters), deep-copied.

        :return: a dict of numpy arrays and plain Python values.
        """
        state: dict[str, Any] = {
            "name": self.name,
            "dim": self.dim,
            "generation": self.generation,
            "population_size": self.population_size,
            "initial_std": self.initial_std,
            "flat_generations": self.flat_generations,
            **self._distribution_state(),
            "rng": copy.deepcopy(self.rng.bit_generator.state),
            "best_theta": self.best_theta,
            "best_return": self._best_return,
            "best_context": self.best_context,
        }
        state.update(copy.deepcopy(self._extra_state()))
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict` (states written before the best-so-far existed load with
        none).

        :param state: the state.
        :raises ValueError: when it belongs to another optimizer or dimension.
        """
        if (
            state.get("name") != self.name
            or int(state.get("dim", -1)) != self.dim
            or int(state.get("context_dim", 0)) != self.context_dim
        ):
            context = lambda k: f" and context_dim {k}" if k else ""  # noqa: E731
            raise ValueError(
                f"state of optimizer {state.get('name')!r} with dim {state.get('dim')}"
                f"{context(state.get('context_dim'))} cannot be loaded into {self.name!r} with dim {self.dim}"
                f"{context(self.context_dim)}"
            )
        state = copy.deepcopy(state)
        self.generation = int(state["generation"])
        self.population_size = int(state["population_size"])
        self.initial_std = float(state.get("initial_std", self.initial_std))
        self.flat_generations = int(state.get("flat_generations", 0))
        self._load_distribution_state(state)
        self.rng.bit_generator.state = state["rng"]
        best_theta, best_return, best_context = (state.get(k) for k in ("best_theta", "best_return", "best_context"))
        self._best_theta = None if best_theta is None else np.asarray(best_theta, dtype=np.float64)
        self._best_return = None if best_return is None else float(best_return)
        self._best_context = None if best_context is None else np.asarray(best_context, dtype=np.float64)
        self._load_extra_state(state)

    @abstractmethod
    def _distribution_state(self) -> dict[str, Any]:
        """The distribution's entries of :meth:`state_dict` (copies)."""

    @abstractmethod
    def _load_distribution_state(self, state: dict[str, Any]) -> None:
        """Rebuild the distribution from :meth:`_distribution_state`'s entries."""

    def _extra_state(self) -> dict[str, Any]:
        """The subclass's entries of :meth:`state_dict` (deep-copied by it): ``state_attributes`` by default."""
        return {key: getattr(self, key) for key in self.state_attributes}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`_extra_state`'s entries (from a deep copy of the state)."""
        for key in self.state_attributes:
            setattr(self, key, state[key])

    def __repr__(self) -> str:
        return f"{type(self).__name__}(dim={self.dim}, population_size={self.population_size})"


class SearchOptimizer(AskTellOptimizer[Gaussian | DiagGaussian]):
    """Base of the optimizers of a Gaussian search distribution ``N(mu, Sigma)`` (full or diagonal covariance),
    with ask/tell updates (see :class:`AskTellOptimizer` for ``tell``, flat generations, best so far and ``stop``).

    :param dim: dimension of the search space.
    :param mean: initial mean (default zeros).
    :param sigma: initial standard deviation (isotropic).
    :param seed: seed of the optimizer's random generator.
    :param population_size: candidates per ``ask()`` (default: algorithm specific).
    :param diagonal: keep a diagonal covariance instead of a full one; None (default): diagonal above
        :data:`FULL_COVARIANCE_MAX_DIM` dimensions (:func:`resolve_diagonal`). The resolved value is saved.
    """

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
        super().__init__(dim, sigma=sigma, seed=seed)
        mean_arr = np.zeros(self.dim) if mean is None else np.asarray(mean, dtype=np.float64).reshape(-1)
        if mean_arr.shape[0] != self.dim:
            raise ValueError(f"mean has length {mean_arr.shape[0]}, expected dim={self.dim}")
        self.diagonal = resolve_diagonal(self.dim, diagonal, type(self).__name__)
        self.dist = (
            DiagGaussian(mean_arr, sigma) if self.diagonal else Gaussian(mean_arr, chol=sigma * np.eye(self.dim))
        )
        self._set_population_size(population_size, self.default_population_size(self.dim))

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

    def mean_for(self, contexts: np.ndarray) -> np.ndarray:
        """The mean, once per context (the distribution does not depend on them).

        :param contexts: contexts ``(n, k)`` (only their number is used).
        :return: means ``(n, dim)``.
        """
        return np.tile(self.dist.mean, (np.atleast_2d(np.asarray(contexts)).shape[0], 1))

    def _check_contexts(self, contexts: np.ndarray | None, n: int | None, method: str) -> np.ndarray | None:
        if contexts is not None:
            raise ValueError(f"{type(self).__name__} is not contextual: call {method}() without contexts")
        return None

    def _sample(self, n: int | None, contexts: np.ndarray | None) -> np.ndarray:
        return self.dist.sample(self._n(n), self.rng)

    def _kl_from(self, old: Gaussian | DiagGaussian, contexts: np.ndarray | None) -> float:
        return self.dist.kl(old)

    def _location(self) -> np.ndarray:
        return self.dist.mean

    def _set_location(self, mean: np.ndarray) -> None:
        self.dist.mean = mean.copy()

    def _update_distribution(
        self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None
    ) -> dict[str, float]:
        return self._update(thetas, returns)

    @abstractmethod
    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        """Set ``self.dist`` to the updated distribution; return extra statistics."""

    def _distribution_state(self) -> dict[str, Any]:
        return {"diagonal": self.diagonal, "mean": self.dist.mean.copy(), "factor": self.dist.factor.copy()}

    def _load_distribution_state(self, state: dict[str, Any]) -> None:
        self.diagonal = bool(state["diagonal"])
        mean, factor = (
            np.asarray(state["mean"], dtype=np.float64),
            np.asarray(state["factor"], dtype=np.float64),
        )
        self.dist = DiagGaussian(mean, factor) if self.diagonal else Gaussian(mean, chol=factor)

    # ------------------------------------------------------------------ helpers
    def _n(self, n: int | None) -> int:
        n = self.population_size if n is None else int(n)
        if n < 2:
            raise ValueError(f"ask() needs n >= 2 candidates, got {n}")
        return n
