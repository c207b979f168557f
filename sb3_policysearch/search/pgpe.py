"""Policy gradients with parameter-based exploration (Sehnke, Rueckstiess et al. 2008/2010)."""

from __future__ import annotations

import numpy as np

from sb3_policysearch.search.base import SearchOptimizer, default_population_size
from sb3_policysearch.search.gaussian import DiagGaussian
from sb3_policysearch.search.utils import ReturnTransform, transform_returns

__all__ = ["PGPEOptimizer", "optimal_baseline"]


def optimal_baseline(scores: np.ndarray, returns: np.ndarray) -> np.ndarray:
    """Per-parameter minimum-variance baseline ``b_j = sum_i g_ij^2 R_i / sum_i g_ij^2``.

    The lecture's "optimal baseline" for the likelihood-ratio gradient ``sum_i g_i (R_i - b)``, taken per
    gradient component ``j``.

    :param scores: ``g_ij = d log pi(theta_i) / d omega_j``, shape ``(n, d)``.
    :param returns: returns ``(n,)``.
    :return: baselines ``(d,)`` (the mean return where a score column is all zero).
    """
    g2 = scores**2
    denom = g2.sum(axis=0)
    num = g2.T @ returns
    fallback = float(np.mean(returns))
    return np.where(denom > 1e-300, num / np.maximum(denom, 1e-300), fallback)


class PGPEOptimizer(SearchOptimizer):
    """PGPE on a diagonal Gaussian ``N(mu, diag(sigma^2))``, with the standard deviation learned in log space.

    With symmetric sampling, ``theta_i^+- = mu +- eps_i`` and (Sehnke et al. 2010, eqs. 11-13, here in log
    space and with the natural-gradient scaling of the lecture's likelihood-ratio gradient):

    ``mu' = mu + lr * (1/m) sum_i eps_i (r_i^+ - r_i^-) / 2``,

    ``log sigma_j' = log sigma_j + clip(lr_sigma * (1/m) sum_i g_ij (rbar_i - b_j), +-max_log_std_change)``,

    with ``g_ij = eps_ij^2 / sigma_j^2 - 1`` the score of ``log sigma_j``, ``rbar_i = (r_i^+ + r_i^-) / 2``
    and ``b_j`` the per-parameter optimal baseline (:func:`optimal_baseline`). Without symmetric sampling the
    mean step is ``lr * (1/n) sum_i eps_i (r_i - b_j)`` with the optimal baseline of the mean's score. Returns
    are first made scale-free (``return_transform``).

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation, even when symmetric (default ``2 (4 + floor(3 ln d))``).
    :param learning_rate: step size of the mean, in units of the exploration noise.
    :param sigma_learning_rate: step size of ``log sigma``.
    :param max_log_std_change: bound on the per-step change of each ``log sigma_j``.
    :param symmetric: use symmetric (antithetic) sampling.
    :param return_transform: ``"normalize"`` (z-score), ``"rank"`` (centered ranks) or ``"none"``.
    :param min_sigma: lower bound on every ``sigma_j``.
    """

    name = "pgpe"
    state_attributes = (
        "learning_rate",
        "sigma_learning_rate",
        "max_log_std_change",
        "symmetric",
        "return_transform",
        "min_sigma",
    )

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        learning_rate: float = 1.0,
        sigma_learning_rate: float = 0.2,
        max_log_std_change: float = 0.2,
        symmetric: bool = True,
        return_transform: ReturnTransform = "normalize",
        min_sigma: float = 1e-12,
    ):
        super().__init__(dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, diagonal=True)
        if symmetric and self.population_size % 2:
            raise ValueError(f"symmetric PGPE needs an even population_size, got {self.population_size}")
        if learning_rate <= 0 or sigma_learning_rate < 0 or max_log_std_change <= 0:
            raise ValueError("learning rates and max_log_std_change must be positive")
        transform_returns(np.zeros(2), return_transform)  # validates the name
        self.learning_rate = float(learning_rate)
        self.sigma_learning_rate = float(sigma_learning_rate)
        self.max_log_std_change = float(max_log_std_change)
        self.symmetric = bool(symmetric)
        self.return_transform: ReturnTransform = return_transform
        self.min_sigma = float(min_sigma)

    @staticmethod
    def default_population_size(dim: int) -> int:
        """``2 * (4 + floor(3 ln d))``: an even population.

        :param dim: search dimension.
        :return: population size.
        """
        return 2 * default_population_size(dim)

    def _sample(self, n: int | None, contexts: np.ndarray | None) -> np.ndarray:
        """``n`` candidates (even when symmetric); symmetric sampling returns ``[mu + eps; mu - eps]``."""
        n = self._n(n)
        if not self.symmetric:
            return self.dist.sample(n, self.rng)
        if n % 2:
            raise ValueError(f"symmetric PGPE samples pairs: n must be even, got {n}")
        eps = self.rng.standard_normal((n // 2, self.dim)) * self.dist.std
        return np.concatenate([self.dist.mean + eps, self.dist.mean - eps])

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        assert isinstance(self.dist, DiagGaussian)
        mu, sigma = self.dist.mean, self.dist.std
        r = transform_returns(returns, self.return_transform)
        n = thetas.shape[0]
        if self.symmetric:
            if n % 2:
                raise ValueError("symmetric PGPE needs the pairs returned by ask(): got an odd population")
            m = n // 2
            eps = thetas[:m] - mu
            if not np.allclose(thetas[m:], mu - eps, rtol=1e-9, atol=1e-9 * (1.0 + np.abs(mu).max())):
                raise ValueError(
                    "symmetric PGPE expects [mu + eps; mu - eps] as returned by ask() (same order): "
                    "pass the candidates of the last ask() unchanged"
                )
            r_plus, r_minus = r[:m], r[m:]
            mean_step = eps.T @ ((r_plus - r_minus) / 2.0) / m
            r_bar = (r_plus + r_minus) / 2.0
        else:
            eps = thetas - mu
            g_mu = eps / sigma
            centred = r[:, None] - optimal_baseline(g_mu, r)[None, :]
            mean_step = np.mean(eps * centred, axis=0)
            r_bar = r
        g_sigma = (eps / sigma) ** 2 - 1.0
        centred_sigma = r_bar[:, None] - optimal_baseline(g_sigma, r_bar)[None, :]
        log_step = self.sigma_learning_rate * np.mean(g_sigma * centred_sigma, axis=0)
        log_step = np.clip(log_step, -self.max_log_std_change, self.max_log_std_change)
        new_sigma = np.maximum(sigma * np.exp(log_step), self.min_sigma)
        self.dist = DiagGaussian(mu + self.learning_rate * mean_step, new_sigma)
        return {"mean_step_norm": float(np.linalg.norm(self.learning_rate * mean_step))}
