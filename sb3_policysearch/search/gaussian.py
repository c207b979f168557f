"""Gaussian search distributions: full covariance (Cholesky-parametrised), diagonal, and contextual.

The lecture's model-free updates all act on ``pi(theta; omega) = N(theta | mu, Sigma)`` (slide "Model-Free
Policy Updates"); the contextual form ``pi(theta | c) = N(theta | M phi(c), Sigma)`` is the one used for
"Adaptation of Skills". Sampling, log-densities, entropies and KLs are all computed from the Cholesky factor.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg

from sb3_policysearch.search.linalg import (
    LOG_2PI,
    cholesky,
    gaussian_entropy,
    gaussian_kl,
    log_det_from_chol,
    symmetrize,
)

__all__ = ["ContextualGaussian", "DiagGaussian", "Gaussian", "constant_context_features", "default_context_features"]


def _vector(x: np.ndarray | float | list[float], name: str, dim: int | None = None) -> np.ndarray:
    arr = np.array(x, dtype=np.float64, copy=True).reshape(-1)
    if dim is not None and arr.shape[0] != dim:
        raise ValueError(f"{name} has length {arr.shape[0]}, expected {dim}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _check_samples(x: np.ndarray, dim: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != dim:
        raise ValueError(f"samples must have shape (n, {dim}), got {x.shape}")
    return x


def _normalised_weights(n: int, weights: np.ndarray | None) -> np.ndarray:
    if weights is None:
        return np.full(n, 1.0 / n)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n,) or np.any(w < 0) or not np.all(np.isfinite(w)) or np.sum(w) <= 0:
        raise ValueError(f"weights must be {n} finite non-negative numbers with a positive sum")
    return w / np.sum(w)


def _bias_correction(w: np.ndarray, unbiased: bool) -> float:
    return max(1.0 - float(w @ w), 1e-12) if unbiased else 1.0


class Gaussian:
    """``N(mean, L L^T)`` with a full covariance kept as its lower Cholesky factor ``L``.

    :param mean: mean vector ``(d,)``.
    :param cov: covariance ``(d, d)``; give either ``cov`` or ``chol`` (default: identity).
    :param chol: lower Cholesky factor of the covariance.
    """

    def __init__(self, mean: np.ndarray, cov: np.ndarray | None = None, *, chol: np.ndarray | None = None):
        self.mean = _vector(mean, "mean")
        d = self.mean.shape[0]
        if cov is not None and chol is not None:
            raise ValueError("give either cov or chol, not both")
        if chol is not None:
            chol = np.tril(np.asarray(chol, dtype=np.float64))
            if chol.shape != (d, d):
                raise ValueError(f"chol has shape {chol.shape}, expected {(d, d)}")
            self.chol = chol
        elif cov is not None:
            cov = np.asarray(cov, dtype=np.float64)
            if cov.shape != (d, d):
                raise ValueError(f"cov has shape {cov.shape}, expected {(d, d)}")
            self.chol = cholesky(cov)
        else:
            self.chol = np.eye(d)

    @property
    def dim(self) -> int:
        """Dimension ``d``."""
        return int(self.mean.shape[0])

    @property
    def cov(self) -> np.ndarray:
        """Covariance ``L L^T``."""
        return self.chol @ self.chol.T

    @property
    def precision(self) -> np.ndarray:
        """Precision ``Sigma^-1`` by two triangular solves."""
        inv_l = scipy.linalg.solve_triangular(self.chol, np.eye(self.dim), lower=True)
        return symmetrize(inv_l.T @ inv_l)

    @property
    def std(self) -> np.ndarray:
        """Marginal standard deviations."""
        return np.sqrt(np.sum(self.chol**2, axis=1))

    @property
    def factor(self) -> np.ndarray:
        """The covariance factor the distribution is kept as: the lower Cholesky factor ``L``."""
        return self.chol

    def with_factor(self, factor: np.ndarray) -> Gaussian:
        """The same mean with another covariance factor.

        :param factor: lower Cholesky factor ``(d, d)``.
        :return: ``N(mean, factor factor')``.
        """
        return Gaussian(self.mean, chol=factor)

    def log_det_cov(self) -> float:
        """``log det Sigma``."""
        return log_det_from_chol(self.chol)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` samples ``mean + L z`` with ``z ~ N(0, I)``.

        :param n: number of samples.
        :param rng: random generator.
        :return: samples ``(n, d)``.
        """
        z = rng.standard_normal((n, self.dim))
        return self.mean + z @ self.chol.T

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        """Log-density of each row of ``x``.

        :param x: samples ``(n, d)`` or ``(d,)``.
        :return: log-densities ``(n,)``.
        """
        x = _check_samples(x, self.dim)
        z = scipy.linalg.solve_triangular(self.chol, (x - self.mean).T, lower=True)
        return -0.5 * (np.sum(z**2, axis=0) + self.dim * LOG_2PI + self.log_det_cov())

    def entropy(self) -> float:
        """Differential entropy in nats."""
        return gaussian_entropy(self.chol)

    def kl(self, other: Gaussian | DiagGaussian) -> float:
        """``KL(self || other)``.

        :param other: the reference Gaussian.
        :return: the KL divergence in nats.
        """
        return gaussian_kl(self.mean, self.chol, other.mean, _factor(other))

    def natural_params(self) -> tuple[np.ndarray, np.ndarray]:
        """Natural (canonical) parameters ``(Sigma^-1 mu, Sigma^-1)``."""
        prec = self.precision
        return prec @ self.mean, prec

    @classmethod
    def from_natural(cls, linear: np.ndarray, precision: np.ndarray) -> Gaussian:
        """Build from natural parameters ``(Sigma^-1 mu, Sigma^-1)``.

        :param linear: ``Sigma^-1 mu``.
        :param precision: ``Sigma^-1``, symmetric positive definite.
        :return: the Gaussian.
        """
        lp = cholesky(precision)
        mean = scipy.linalg.cho_solve((lp, True), linear)
        inv_lp = scipy.linalg.solve_triangular(lp, np.eye(lp.shape[0]), lower=True)
        return cls(mean, cov=inv_lp.T @ inv_lp)

    @classmethod
    def fit(cls, x: np.ndarray, weights: np.ndarray | None = None, unbiased: bool = False) -> Gaussian:
        """Weighted maximum-likelihood fit: ``mu = sum w x / sum w``, ``Sigma = sum w (x-mu)(x-mu)' / sum w``.

        :param x: samples ``(n, d)``.
        :param weights: non-negative weights ``(n,)`` (default uniform).
        :param unbiased: divide the covariance by ``1 - sum w_i^2`` (normalised ``w``), the unbiased weighted
            estimate, which keeps few effective samples from shrinking the covariance.
        :return: the fitted Gaussian (diagonal jitter added if the sample covariance is singular).
        """
        x = np.asarray(x, dtype=np.float64)
        w = _normalised_weights(x.shape[0], weights)
        mean = w @ x
        diff = x - mean
        return cls(mean, cov=(diff * w[:, None]).T @ diff / _bias_correction(w, unbiased))

    def copy(self) -> Gaussian:
        """A deep copy."""
        return Gaussian(self.mean.copy(), chol=self.chol.copy())


class DiagGaussian:
    """``N(mean, diag(std^2))``.

    :param mean: mean vector ``(d,)``.
    :param std: standard deviations ``(d,)`` or a scalar (default 1).
    """

    def __init__(self, mean: np.ndarray, std: np.ndarray | float = 1.0):
        self.mean = _vector(mean, "mean")
        std_arr = np.broadcast_to(np.asarray(std, dtype=np.float64), self.mean.shape).copy()
        if np.any(std_arr <= 0) or not np.all(np.isfinite(std_arr)):
            raise ValueError("std must be positive and finite")
        self.std = std_arr

    @property
    def dim(self) -> int:
        """Dimension ``d``."""
        return int(self.mean.shape[0])

    @property
    def cov(self) -> np.ndarray:
        """Covariance ``diag(std^2)`` as a ``(d, d)`` matrix: a convenience for small ``d`` that no optimizer of
        this package calls on a diagonal distribution (at ``d = 200 000`` it would take 320 GB); the update rules
        use :attr:`std` (:attr:`factor`)."""
        return np.diag(self.std**2)

    @property
    def chol(self) -> np.ndarray:
        """Cholesky factor ``diag(std)`` as a ``(d, d)`` matrix (a convenience, see :attr:`cov`)."""
        return np.diag(self.std)

    @property
    def factor(self) -> np.ndarray:
        """The covariance factor the distribution is kept as: the standard deviations ``(d,)``."""
        return self.std

    def with_factor(self, factor: np.ndarray) -> DiagGaussian:
        """The same mean with other standard deviations.

        :param factor: standard deviations ``(d,)``.
        :return: ``N(mean, diag(factor^2))``.
        """
        return DiagGaussian(self.mean, factor)

    @property
    def precision(self) -> np.ndarray:
        """Precision ``diag(std^-2)`` as a ``(d, d)`` matrix (a convenience, see :attr:`cov`)."""
        return np.diag(self.std**-2)

    def log_det_cov(self) -> float:
        """``log det Sigma``."""
        return log_det_from_chol(self.std)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Draw ``n`` samples.

        :param n: number of samples.
        :param rng: random generator.
        :return: samples ``(n, d)``.
        """
        return self.mean + rng.standard_normal((n, self.dim)) * self.std

    def log_prob(self, x: np.ndarray) -> np.ndarray:
        """Log-density of each row of ``x``.

        :param x: samples ``(n, d)`` or ``(d,)``.
        :return: log-densities ``(n,)``.
        """
        x = _check_samples(x, self.dim)
        z = (x - self.mean) / self.std
        return -0.5 * (np.sum(z**2, axis=1) + self.dim * LOG_2PI + self.log_det_cov())

    def entropy(self) -> float:
        """Differential entropy in nats."""
        return gaussian_entropy(self.std)

    def kl(self, other: Gaussian | DiagGaussian) -> float:
        """``KL(self || other)``.

        :param other: the reference Gaussian.
        :return: the KL divergence in nats.
        """
        return gaussian_kl(self.mean, self.std, other.mean, _factor(other))

    def natural_params(self) -> tuple[np.ndarray, np.ndarray]:
        """Natural parameters ``(Sigma^-1 mu, Sigma^-1)`` (the precision as a diagonal matrix)."""
        prec = self.std**-2
        return prec * self.mean, np.diag(prec)

    @classmethod
    def from_natural(cls, linear: np.ndarray, precision: np.ndarray) -> DiagGaussian:
        """Build from natural parameters.

        :param linear: ``Sigma^-1 mu``.
        :param precision: diagonal precision, as a vector or a diagonal matrix.
        :return: the Gaussian.
        """
        prec = np.diag(precision) if np.ndim(precision) == 2 else np.asarray(precision)
        return cls(linear / prec, prec**-0.5)

    @classmethod
    def fit(cls, x: np.ndarray, weights: np.ndarray | None = None, unbiased: bool = False) -> DiagGaussian:
        """Weighted maximum-likelihood fit of mean and per-coordinate variances.

        :param x: samples ``(n, d)``.
        :param weights: non-negative weights ``(n,)`` (default uniform).
        :param unbiased: divide the variances by ``1 - sum w_i^2`` (see :meth:`Gaussian.fit`).
        :return: the fitted Gaussian (variances floored at ``1e-300``).
        """
        x = np.asarray(x, dtype=np.float64)
        w = _normalised_weights(x.shape[0], weights)
        mean = w @ x
        var = w @ (x - mean) ** 2 / _bias_correction(w, unbiased)
        return cls(mean, np.sqrt(np.maximum(var, 1e-300)))

    def copy(self) -> DiagGaussian:
        """A deep copy."""
        return DiagGaussian(self.mean.copy(), self.std.copy())


AnyGaussian = Gaussian | DiagGaussian


def _factor(g: AnyGaussian) -> np.ndarray:
    return g.factor


def constant_context_features(contexts: np.ndarray) -> np.ndarray:
    """``phi(c) = [1]``: a search mean that does not depend on the context (for policies that take the context
    as an input themselves, e.g. a gain on the goal error).

    :param contexts: contexts ``(n, k)``.
    :return: ones ``(n, 1)``.
    """
    return np.ones((np.atleast_2d(np.asarray(contexts)).shape[0], 1))


def default_context_features(contexts: np.ndarray) -> np.ndarray:
    """The default feature map ``phi(c) = [1, c]``.

    :param contexts: contexts ``(n, k)``.
    :return: features ``(n, k + 1)``.
    """
    contexts = np.atleast_2d(np.asarray(contexts, dtype=np.float64))
    return np.concatenate([np.ones((contexts.shape[0], 1)), contexts], axis=1)


def quadratic_context_features(contexts: np.ndarray) -> np.ndarray:
    """``phi(c) = [1, c, c_i c_j (i <= j)]``: a mean quadratic in the context (for parameters that depend on the
    context nonlinearly, e.g. a joint-space goal as a function of a task-space target).

    :param contexts: contexts ``(n, k)``.
    :return: features ``(n, 1 + k + k (k + 1) / 2)``.
    """
    contexts = np.atleast_2d(np.asarray(contexts, dtype=np.float64))
    rows, cols = np.triu_indices(contexts.shape[1])
    return np.concatenate([default_context_features(contexts), contexts[:, rows] * contexts[:, cols]], axis=1)


class ContextualGaussian:
    """``pi(theta | c) = N(theta | M phi(c), L L^T)``: a linear-in-features mean and a shared covariance.

    :param gain: the matrix ``M`` of shape ``(d, f)``, ``f`` the number of features.
    :param chol: lower Cholesky factor of the shared covariance ``(d, d)`` (default identity).
    :param features: the feature map ``phi`` from contexts ``(n, k)`` to features ``(n, f)``
        (default :func:`default_context_features`, ``[1, c]``).
    """

    def __init__(
        self,
        gain: np.ndarray,
        chol: np.ndarray | None = None,
        features: Callable[[np.ndarray], np.ndarray] = default_context_features,
    ):
        self.gain = np.array(gain, dtype=np.float64, copy=True)
        if self.gain.ndim != 2:
            raise ValueError(f"gain M must be a matrix (d, f), got shape {self.gain.shape}")
        d = self.gain.shape[0]
        self.chol = np.eye(d) if chol is None else np.tril(np.asarray(chol, dtype=np.float64))
        if self.chol.shape != (d, d):
            raise ValueError(f"chol has shape {self.chol.shape}, expected {(d, d)}")
        self.features = features

    @property
    def dim(self) -> int:
        """Dimension ``d`` of ``theta``."""
        return int(self.gain.shape[0])

    @property
    def cov(self) -> np.ndarray:
        """The shared covariance."""
        return self.chol @ self.chol.T

    @property
    def std(self) -> np.ndarray:
        """Marginal standard deviations of the shared covariance (the row norms of ``L``)."""
        return np.sqrt(np.sum(self.chol**2, axis=1))

    @property
    def factor(self) -> np.ndarray:
        """The lower Cholesky factor ``L`` of the shared covariance."""
        return self.chol

    def with_factor(self, factor: np.ndarray) -> ContextualGaussian:
        """The same ``M`` and feature map with another covariance factor.

        :param factor: lower Cholesky factor ``(d, d)``.
        :return: ``N(M phi(c), factor factor')``.
        """
        return ContextualGaussian(self.gain, chol=factor, features=self.features)

    def copy(self) -> ContextualGaussian:
        """A copy (``M`` and ``L`` copied, the feature map shared)."""
        return ContextualGaussian(self.gain.copy(), chol=self.chol.copy(), features=self.features)

    def _phi(self, contexts: np.ndarray) -> np.ndarray:
        phi = np.asarray(self.features(np.atleast_2d(np.asarray(contexts, dtype=np.float64))))
        if phi.ndim != 2 or phi.shape[1] != self.gain.shape[1]:
            raise ValueError(f"feature map returned shape {phi.shape}; expected (n, {self.gain.shape[1]}) to match M")
        return phi

    def mean(self, contexts: np.ndarray) -> np.ndarray:
        """Conditional means ``M phi(c)`` for each context.

        :param contexts: contexts ``(n, k)``.
        :return: means ``(n, d)``.
        """
        return self._phi(contexts) @ self.gain.T

    def condition(self, context: np.ndarray) -> Gaussian:
        """The Gaussian ``pi(theta | c)`` for a single context.

        :param context: one context ``(k,)``.
        :return: the conditional Gaussian.
        """
        return Gaussian(self.mean(np.asarray(context)[None])[0], chol=self.chol)

    def sample(self, contexts: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One sample per context.

        :param contexts: contexts ``(n, k)``.
        :param rng: random generator.
        :return: samples ``(n, d)``.
        """
        means = self.mean(contexts)
        return means + rng.standard_normal(means.shape) @ self.chol.T

    def log_prob(self, thetas: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """``log pi(theta_i | c_i)`` for each pair.

        :param thetas: samples ``(n, d)``.
        :param contexts: contexts ``(n, k)``.
        :return: log-densities ``(n,)``.
        """
        thetas = _check_samples(thetas, self.dim)
        z = scipy.linalg.solve_triangular(self.chol, (thetas - self.mean(contexts)).T, lower=True)
        return -0.5 * (np.sum(z**2, axis=0) + self.dim * LOG_2PI + log_det_from_chol(self.chol))

    def entropy(self) -> float:
        """Entropy of ``pi(theta | c)`` (the same for every context)."""
        return gaussian_entropy(self.chol)

    def expected_kl(self, other: ContextualGaussian, contexts: np.ndarray) -> float:
        """``E_c[KL(self(.|c) || other(.|c))]`` averaged over the given contexts.

        :param other: the reference contextual Gaussian.
        :param contexts: contexts ``(n, k)`` to average over.
        :return: the expected KL in nats.
        """
        diff = self.mean(contexts) - other.mean(contexts)
        # KL = covariance part (shared by all contexts) + the mean part averaged over the contexts
        cov_part = gaussian_kl(np.zeros(self.dim), self.chol, np.zeros(self.dim), other.chol)
        z = scipy.linalg.solve_triangular(other.chol, diff.T, lower=True)
        return float(cov_part + 0.5 * np.mean(np.sum(z**2, axis=0)))
