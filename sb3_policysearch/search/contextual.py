"""Contextual episodic search: ``pi(theta | c) = N(theta | M phi(c), Sigma)`` (the lecture's "Adaptation of
Skills").

This module holds the base of the contextual optimizers and the pieces both use; the update rules are
:class:`~sb3_policysearch.search.contextual_reps.ContextualREPSOptimizer` (contextual REPS, Kupcsik, Deisenroth,
Peters & Neumann 2013; module :mod:`~sb3_policysearch.search.contextual_reps`) and
:class:`~sb3_policysearch.search.contextual_more.ContextualMOREOptimizer` (contextual MORE, Tangkaratt et al. 2017;
module :mod:`~sb3_policysearch.search.contextual_more`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sb3_policysearch.search.base import AskTellOptimizer
from sb3_policysearch.search.duals import project_steps
from sb3_policysearch.search.gaussian import ContextualGaussian, default_context_features
from sb3_policysearch.search.linalg import cholesky

__all__ = [
    "ContextualSearchOptimizer",
    "interpolate_contextual",
    "repeated_context_groups",
    "too_few_contexts",
]


class ContextualSearchOptimizer(AskTellOptimizer[ContextualGaussian]):
    """Base of the contextual optimizers: ``ask(contexts=c)`` draws one candidate per context,
    ``tell(thetas, returns, contexts)`` updates ``M`` and ``Sigma``. Returns are maximised.

    As every optimizer (:class:`~sb3_policysearch.search.base.AskTellOptimizer`): a generation whose returns are
    all equal keeps the distribution (and the sample pools) unchanged, the step size stays inside the bounds of
    :class:`~sb3_policysearch.search.base.StepSizeControl`, :meth:`stop` names the termination criteria met (on
    ``M`` and ``Sigma``), and the best candidate told so far is kept with its return and its context.

    :param dim: dimension of ``theta``.
    :param context_dim: dimension of the context ``c``.
    :param mean: initial ``theta`` for every context (``M = [mean, 0]``), default zeros.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation.
    :param features: the feature map ``phi`` (default ``[1, c]``; it must start with the constant).
    """

    contextual = True

    def __init__(
        self,
        dim: int,
        context_dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        features: Callable[[np.ndarray], np.ndarray] = default_context_features,
    ):
        if int(context_dim) < 1:
            raise ValueError(f"context_dim must be >= 1, got {context_dim}")
        super().__init__(dim, sigma=sigma, seed=seed)
        self.context_dim = int(context_dim)
        n_features = features(np.zeros((1, context_dim))).shape[1]
        gain = np.zeros((dim, n_features))
        gain[:, 0] = 0.0 if mean is None else np.asarray(mean, dtype=np.float64).reshape(dim)
        self.dist = ContextualGaussian(gain, chol=sigma * np.eye(dim), features=features)
        self._set_population_size(population_size, self.default_population_size(dim, n_features))
        # running sums of the non-constant context features [count, sum, sum of squares]: the scale in which
        # ridge penalties and the surrogate's context inputs are expressed (a generation's few contexts may
        # span a tiny range in some direction; their own spread would inflate coefficients there)
        self._n_contexts = 0
        self._feature_sum, self._feature_sq = np.zeros(n_features - 1), np.zeros(n_features - 1)

    @staticmethod
    def default_population_size(dim: int, n_features: int = 2) -> int:
        """``max(16, 2 d + 2 (f - 1))``: the plain ``max(16, 2 d)`` (a full-covariance fit needs more samples
        than dimensions) plus two samples per non-constant context feature of the regression of ``M``.

        :param dim: dimension of ``theta``.
        :param n_features: number of context features ``f`` (with the constant).
        :return: population size.
        """
        return max(16, 2 * dim + 2 * (n_features - 1))

    @property
    def gain(self) -> np.ndarray:
        """The matrix ``M`` (a copy)."""
        return self.dist.gain.copy()

    def mean_for(self, contexts: np.ndarray) -> np.ndarray:
        """``M phi(c)`` for each context.

        :param contexts: contexts ``(n, k)``.
        :return: means ``(n, d)``.
        """
        checked = self._check_contexts(contexts, None, "mean_for")
        assert checked is not None
        return self.dist.mean(checked)

    def feature_scale(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the non-constant context features over every context told so far.

        :return: ``(m, s)``, each ``(f - 1,)``.
        """
        n = max(float(self._n_contexts), 1.0)
        mean = self._feature_sum / n
        return mean, np.sqrt(np.maximum(self._feature_sq / n - mean**2, 0.0)) + 1e-8

    def _check_contexts(self, contexts: np.ndarray | None, n: int | None, method: str) -> np.ndarray:
        if contexts is None:
            raise ValueError(
                f"{type(self).__name__} is contextual: pass {method}(..., contexts=...) of shape "
                f"(n, {self.context_dim})"
            )
        c = np.asarray(contexts, dtype=np.float64)
        c = c.reshape(-1, self.context_dim) if c.ndim == 1 and self.context_dim > 1 else c.reshape(c.shape[0], -1)
        if c.shape[1] != self.context_dim or (n is not None and c.shape[0] != n) or not np.all(np.isfinite(c)):
            raise ValueError(
                f"contexts must be finite with shape ({'n' if n is None else n}, {self.context_dim}), got {c.shape}"
            )
        return c

    def _sample(self, n: int | None, contexts: np.ndarray | None) -> np.ndarray:
        """One candidate per context, ``theta_i ~ N(M phi(c_i), Sigma)`` (``n`` is ignored)."""
        assert contexts is not None
        return self.dist.sample(contexts, self.rng)

    def _observe(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None) -> None:
        assert contexts is not None
        phi = self.dist._phi(contexts)[:, 1:]
        self._n_contexts += phi.shape[0]
        self._feature_sum = self._feature_sum + phi.sum(axis=0)
        self._feature_sq = self._feature_sq + (phi**2).sum(axis=0)

    def _kl_from(self, old: ContextualGaussian, contexts: np.ndarray | None) -> float:
        assert contexts is not None
        return self.dist.expected_kl(old, contexts)

    def _location(self) -> np.ndarray:
        return self.dist.gain

    def _set_location(self, mean: np.ndarray) -> None:
        self.dist.gain[:] = 0.0
        self.dist.gain[:, 0] = mean

    def _update_distribution(
        self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None
    ) -> dict[str, float]:
        assert contexts is not None
        return self._update(thetas, returns, contexts)

    def _update(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray) -> dict[str, float]:
        """Set ``self.dist`` to the updated distribution; return extra statistics."""
        raise NotImplementedError(f"{type(self).__name__} has no update rule")

    def _distribution_state(self) -> dict[str, Any]:
        return {
            "context_dim": self.context_dim,
            "gain": self.dist.gain.copy(),
            "chol": self.dist.chol.copy(),
            "feature_sums": (self._n_contexts, self._feature_sum.copy(), self._feature_sq.copy()),
        }

    def _load_distribution_state(self, state: dict[str, Any]) -> None:
        self.dist = ContextualGaussian(
            np.asarray(state["gain"]), chol=np.asarray(state["chol"]), features=self.dist.features
        )
        n, total, squares = state["feature_sums"]
        self._n_contexts, self._feature_sum, self._feature_sq = int(n), np.asarray(total), np.asarray(squares)


def repeated_context_groups(contexts: np.ndarray) -> np.ndarray | None:
    """The index of each row's distinct context when some contexts repeat (candidates that shared a reset
    seed), else None.

    :param contexts: contexts ``(n, k)``.
    :return: group indices ``(n,)`` or None.
    """
    group = np.unique(contexts, axis=0, return_inverse=True)[1].reshape(-1)
    return group if group.max() + 1 < contexts.shape[0] else None


def too_few_contexts(phi: np.ndarray) -> bool:
    """Fewer distinct context-feature rows than features: the context coefficients are not determined.

    :param phi: context features ``(n, f)``.
    :return: whether the context coefficients are undetermined.
    """
    return bool(np.unique(phi, axis=0).shape[0] < phi.shape[1])


def interpolate_contextual(
    old: ContextualGaussian,
    new: ContextualGaussian,
    contexts: np.ndarray,
    epsilon: float,
    gamma: float | None,
    pool_contexts: np.ndarray | None = None,
) -> tuple[ContextualGaussian, float, float]:
    """:func:`~sb3_policysearch.search.duals.project_steps` for ``M_t = M + t_mean (M' - M)``, ``Sigma_t = (1 -
    t_cov) Sigma + t_cov Sigma'`` under the expected KL over ``contexts`` (and, when given, also over the
    contexts of the whole sample pool: a generation's few contexts do not constrain ``M`` in the directions
    they do not span).

    :param old: the current distribution.
    :param new: the fitted one.
    :param contexts: the generation's contexts.
    :param epsilon: expected-KL bound.
    :param gamma: entropy-loss bound (None: none).
    :param pool_contexts: the contexts of the whole sample pool, or None.
    :return: the distribution taken, its mean step and its covariance step.
    """

    def at(t_mean: float, t_cov: float) -> ContextualGaussian:
        return ContextualGaussian(
            old.gain + t_mean * (new.gain - old.gain),
            chol=cholesky((1 - t_cov) * old.cov + t_cov * new.cov),
            features=old.features,
        )

    def kl(g: ContextualGaussian) -> float:
        value = g.expected_kl(old, contexts)
        return value if pool_contexts is None else max(value, g.expected_kl(old, pool_contexts))

    return project_steps(at, kl, lambda g: g.entropy(), epsilon, None if gamma is None else old.entropy() - gamma)
