"""Natural evolution strategies: xNES and SNES (Wierstra, Schaul, Glasmachers, Sun, Peters & Schmidhuber, JMLR
2014, "Natural Evolution Strategies"; Algorithms 5 and 6 there).

Returns that say nothing change nothing: the utilities sum to zero and tied candidates share theirs
(:func:`nes_utilities`), so a generation of equal returns has all utilities zero, a zero natural gradient and no
step (the base class also skips it and counts it for ``stop()``'s ``flatfitness``). Under purely random returns
the natural-gradient steps are zero-mean noise, and the covariance performs a random walk whose condition number
grows without bound (products of random matrices): the shape's condition is held at ``max_condition`` and every
standard deviation within ``[min_std_ratio, max_std_ratio]`` times the initial step size
(:class:`~sb3_policysearch.search.base.StepSizeControl`), so a run past its own ``stop()`` stays finite.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import scipy.linalg

from sb3_policysearch.search.base import SearchOptimizer, default_population_size
from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.linalg import bound_std
from sb3_policysearch.search.utils import tie_average

__all__ = ["SNESOptimizer", "XNESOptimizer", "nes_utilities"]


def nes_utilities(returns: np.ndarray) -> np.ndarray:
    """Fitness shaping (JMLR 2014, Sec. 3.1): rank-based utilities ``u_k = max(0, ln(lambda/2 + 1) - ln k) /
    sum_j max(0, ln(lambda/2 + 1) - ln j) - 1/lambda`` for the ``k``-th best candidate; they sum to zero. Tied
    candidates share the mean utility of the ranks they span (:func:`~sb3_policysearch.search.utils.tie_average`),
    so equal returns get equal utilities (all zero when every return is equal).

    :param returns: returns ``(lambda,)``, larger is better.
    :return: the utility of each candidate, in the order of ``returns``.
    """
    lam = returns.shape[0]
    raw = np.maximum(0.0, np.log(lam / 2.0 + 1.0) - np.log(np.arange(1, lam + 1)))
    order = np.argsort(-returns, kind="stable")
    utilities = np.empty(lam)
    utilities[order] = tie_average(returns[order], raw / raw.sum() - 1.0 / lam)
    return utilities


def _symmetric_expm(matrix: np.ndarray) -> np.ndarray:
    eigvals, basis = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return (basis * np.exp(eigvals)) @ basis.T


def _condition_reached(stds: np.ndarray, max_condition: float) -> bool:
    """Whether the covariance with these principal standard deviations has reached ``max_condition``."""
    return float(np.max(stds) / np.min(stds)) ** 2 >= max_condition * (1.0 - 1e-6)


def _snes_rate(dim: int) -> float:
    """SNES's default learning rate ``(3 + ln d) / (5 sqrt d)`` (JMLR 2014, Table 1)."""
    return float((3.0 + np.log(dim)) / (5.0 * np.sqrt(dim)))


class XNESOptimizer(SearchOptimizer):
    """Exponential NES: ``x = mu + sigma B z`` with ``det B = 1``, natural-gradient steps in local coordinates.

    With utilities ``u_k`` and ``z_k = (sigma B)^-1 (x_k - mu)``: ``G_delta = sum u_k z_k``, ``G_M = sum u_k (z_k
    z_k' - I)``, ``G_sigma = tr(G_M) / d``, ``G_B = G_M - G_sigma I``; then ``mu += eta_mu sigma B G_delta``,
    ``sigma *= exp(eta_sigma G_sigma / 2)``, ``B = B expm(eta_B G_B / 2)`` (Algorithm 5).

    A full ``B`` costs ``O(d^3)`` per generation. ``diagonal=True`` restricts ``B`` to a diagonal: ``G_M`` is then
    its diagonal ``sum u_k (z_k^2 - 1)`` and the update is SNES's (Algorithm 6) written as ``sigma * diag(B)``,
    with SNES's rates ``(3 + ln d) / (5 sqrt d)`` by default (``d`` shape parameters, not ``d^2``); the default
    ``None`` chooses it above :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` dimensions, with a
    notice. See the module docstring for tied, flat and random returns.

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial step size.
    :param seed: random seed.
    :param population_size: ``lambda`` (default ``4 + floor(3 ln d)``).
    :param eta_mu: mean learning rate.
    :param eta_sigma: step-size learning rate (default ``3 (3 + ln d) / (5 d sqrt(d))``; diagonal:
        ``(3 + ln d) / (5 sqrt(d))``).
    :param eta_b: shape learning rate (default as ``eta_sigma``).
    :param diagonal: diagonal ``B``; ``None``: diagonal above ``FULL_COVARIANCE_MAX_DIM`` dimensions.
    """

    name = "xnes"
    state_attributes: ClassVar[tuple[str, ...]] = ("sigma", "shape", "eta_mu", "eta_sigma", "eta_b")

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        eta_mu: float = 1.0,
        eta_sigma: float | None = None,
        eta_b: float | None = None,
        diagonal: bool | None = None,
    ):
        super().__init__(dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, diagonal=diagonal)
        if self.diagonal:
            default_rate = _snes_rate(dim)
        else:
            default_rate = 3.0 * (3.0 + np.log(dim)) / (5.0 * dim * np.sqrt(dim))
        self.eta_mu = float(eta_mu)
        self.eta_sigma = float(default_rate if eta_sigma is None else eta_sigma)
        self.eta_b = float(default_rate if eta_b is None else eta_b)
        self.sigma = float(sigma)
        self.shape: np.ndarray = np.ones(dim) if self.diagonal else np.eye(dim)

    @staticmethod
    def default_population_size(dim: int) -> int:
        """``4 + floor(3 ln d)``.

        :param dim: search dimension.
        :return: population size.
        """
        return default_population_size(dim)

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        d, mean = self.dim, self.dist.mean
        u = nes_utilities(returns)
        if self.diagonal:  # B = diag(shape): the diagonal of G_M only
            factor = self.sigma * self.shape
            z = (thetas - mean) / factor
            g_delta = u @ z
            g_m = u @ (z**2) - u.sum()
            g_sigma = float(np.mean(g_m))
            new_mean = mean + self.eta_mu * factor * g_delta
            self.sigma *= float(np.exp(0.5 * self.eta_sigma * g_sigma))
            self.shape = self.shape * np.exp(0.5 * self.eta_b * (g_m - g_sigma))
        else:
            factor = self.sigma * self.shape
            z = scipy.linalg.solve(factor, (thetas - mean).T).T
            g_delta = u @ z
            g_m = (z * u[:, None]).T @ z - u.sum() * np.eye(d)
            g_sigma = float(np.trace(g_m)) / d
            g_b = g_m - g_sigma * np.eye(d)
            new_mean = mean + self.eta_mu * factor @ g_delta
            self.sigma *= float(np.exp(0.5 * self.eta_sigma * g_sigma))
            self.shape = self.shape @ _symmetric_expm(0.5 * self.eta_b * g_b)
        self.dist.mean = new_mean
        self._sync_dist()
        return {"sigma": self.sigma}

    def _sync_dist(self) -> None:
        mean = self.dist.mean
        if self.diagonal:
            self.dist = DiagGaussian(mean, self.sigma * self.shape)
        else:
            a = self.sigma * self.shape
            self.dist = Gaussian(mean, cov=a @ a.T)

    def _bound_step_size(self) -> bool:
        """Hold the condition of ``B B'`` at ``max_condition`` (its singular values below ``max / sqrt(
        max_condition)`` raised, :func:`~sb3_policysearch.search.linalg.bound_std`, then ``det B = 1`` restored into
        ``sigma``) and clip ``sigma`` so that every standard deviation ``sigma s_j(B)`` lies within ``[min_std_ratio,
        max_std_ratio] * sigma_0``; the base class calls it after every update.

        :return: whether anything was changed.
        """
        if self.diagonal:
            singular = np.abs(self.shape)
        else:
            basis_left, singular, basis_right = np.linalg.svd(self.shape)
        bounded, _ = bound_std(singular, 0.0, np.inf, self.max_condition)
        changed = bounded is not None
        if bounded is not None:
            scale = float(np.exp(np.mean(np.log(bounded))))  # det B = 1 again; the scale goes into sigma
            singular = bounded / scale
            self.sigma *= scale
            self.shape = singular if self.diagonal else (basis_left * singular) @ basis_right
        lower = self.min_std_ratio * self.initial_std / float(np.min(singular))
        upper = self.max_std_ratio * self.initial_std / float(np.max(singular))
        sigma = float(min(max(self.sigma, lower), upper))
        changed = changed or sigma != self.sigma
        if changed:
            self.sigma = sigma
            self._sync_dist()
        return changed

    def stop(self) -> list[str]:
        """The criteria of :meth:`SearchOptimizer.stop`, and ``conditioncov`` when the condition of ``B B'``
        reached ``max_condition`` (pycma's name).

        :return: the names of the criteria met.
        """
        reasons = super().stop()
        if "nonfinite" in reasons or not (np.isfinite(self.sigma) and np.all(np.isfinite(self.shape))):
            return ["nonfinite"]
        singular = np.abs(self.shape) if self.diagonal else np.linalg.svd(self.shape, compute_uv=False)
        if _condition_reached(singular, self.max_condition):
            reasons.append("conditioncov")
        return reasons


class SNESOptimizer(SearchOptimizer):
    """Separable NES: ``x = mu + sigma * z`` with a vector ``sigma`` (Algorithm 6), ``O(d)`` per candidate:
    ``mu += eta_mu sigma * sum u_k z_k``, ``sigma *= exp(eta_sigma / 2 sum u_k (z_k^2 - 1))``. See the module
    docstring for tied, flat and random returns.

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: ``lambda`` (default ``4 + floor(3 ln d)``).
    :param eta_mu: mean learning rate.
    :param eta_sigma: step-size learning rate (default ``(3 + ln d) / (5 sqrt(d))``).
    """

    name = "snes"
    state_attributes: ClassVar[tuple[str, ...]] = ("eta_mu", "eta_sigma")

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        eta_mu: float = 1.0,
        eta_sigma: float | None = None,
    ):
        super().__init__(dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, diagonal=True)
        self.eta_mu = float(eta_mu)
        self.eta_sigma = float(_snes_rate(dim) if eta_sigma is None else eta_sigma)

    @staticmethod
    def default_population_size(dim: int) -> int:
        """``4 + floor(3 ln d)``.

        :param dim: search dimension.
        :return: population size.
        """
        return default_population_size(dim)

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, Any]:
        old = self.dist
        assert isinstance(old, DiagGaussian)
        u = nes_utilities(returns)
        z = (thetas - old.mean) / old.std
        new_mean = old.mean + self.eta_mu * old.std * (u @ z)
        new_std = old.std * np.exp(0.5 * self.eta_sigma * (u @ (z**2 - 1.0)))
        self.dist = DiagGaussian(new_mean, new_std)
        return {}

    def stop(self) -> list[str]:
        """The criteria of :meth:`SearchOptimizer.stop`, and ``conditioncov`` when the ratio of the largest to the
        smallest variance reached ``max_condition`` (pycma's name).

        :return: the names of the criteria met.
        """
        reasons = super().stop()
        if "nonfinite" not in reasons and _condition_reached(self.dist.std, self.max_condition):
            reasons.append("conditioncov")
        return reasons
