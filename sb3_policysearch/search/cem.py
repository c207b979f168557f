"""Cross-entropy method (Rubinstein 1999; Mannor et al. 2004; noisy CEM of Szita & Lorincz 2006)."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sb3_policysearch.search.base import SearchOptimizer
from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.utils import tie_average

__all__ = ["CEMOptimizer"]


class CEMOptimizer(SearchOptimizer):
    """Cross-entropy search: refit the Gaussian to the elite candidates.

    Update (maximum-likelihood fit to the top ``n_e = ceil(elite_fraction * n)`` candidates, then smoothing):

    ``mu' = (1 - alpha) mean(elite) + alpha mu``,
    ``Sigma' = (1 - alpha) cov(elite) + alpha Sigma + z_k I``, ``z_k = extra_noise * sigma_0^2 * noise_decay^k``,

    where ``cov(elite)`` is taken around the elite mean and ``z_k`` is the decaying extra noise of noisy CEM
    (Szita & Lorincz 2006). Without it the elite fit shrinks the variance faster than the mean travels (on a
    sphere the search stalls about ``2 sigma_0`` from where it started), so it is on by default; set
    ``extra_noise=0`` for the textbook method.

    Returns that say nothing: a generation of equal returns has no elites and keeps the distribution (a refit to
    arbitrary "elites" would shrink it by the elite fit's ``(n_e - 1) / n_e`` per generation); ties at the elite
    boundary share their elite places (:meth:`sample_weights`).

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation (default ``max(16, 2 * (4 + floor(3 ln d)))``).
    :param diagonal: fit a diagonal covariance (None: above ``FULL_COVARIANCE_MAX_DIM`` dimensions).
    :param elite_fraction: fraction of the population used for the fit (at least 2 candidates).
    :param smoothing: ``alpha`` in ``[0, 1)``, the weight kept on the previous distribution.
    :param extra_noise: variance added to every coordinate after the fit, in units of ``sigma_0^2``.
    :param noise_decay: per-generation factor on ``extra_noise``.
    """

    name = "cem"
    #: divide the refitted covariance by ``1 - sum w^2`` (off for CEM: the textbook ML fit)
    unbiased_fit = False
    state_attributes: ClassVar[tuple[str, ...]] = (
        "elite_fraction",
        "smoothing",
        "extra_noise",
        "noise_decay",
        "sigma0",
    )

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        diagonal: bool | None = None,
        elite_fraction: float = 0.25,
        smoothing: float = 0.0,
        extra_noise: float = 0.3,
        noise_decay: float = 0.98,
    ):
        super().__init__(dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, diagonal=diagonal)
        if not 0.0 < elite_fraction <= 1.0:
            raise ValueError(f"elite_fraction must be in (0, 1], got {elite_fraction}")
        if not 0.0 <= smoothing < 1.0:
            raise ValueError(f"smoothing must be in [0, 1), got {smoothing}")
        if extra_noise < 0 or not 0 < noise_decay <= 1:
            raise ValueError("extra_noise must be >= 0 and noise_decay in (0, 1]")
        self.elite_fraction = float(elite_fraction)
        self.smoothing = float(smoothing)
        self.extra_noise = float(extra_noise)
        self.noise_decay = float(noise_decay)
        self.sigma0 = float(sigma)

    @staticmethod
    def default_population_size(dim: int) -> int:
        """``max(16, 2 * (4 + floor(3 ln d)))``.

        :param dim: search dimension.
        :return: population size.
        """
        return max(16, 2 * (4 + int(np.floor(3.0 * np.log(max(dim, 1))))))

    def n_elite(self, n: int) -> int:
        """Number of elites for a population of ``n``.

        :param n: population size.
        :return: ``max(2, ceil(elite_fraction * n))`` (at most ``n``).
        """
        return min(n, max(2, int(np.ceil(self.elite_fraction * n))))

    def sample_weights(self, returns: np.ndarray) -> np.ndarray:
        """The weights of the maximum-likelihood refit: uniform over the elites, zero elsewhere.

        Ties are not information: when the elite boundary falls inside a group of equal returns, the group shares
        the elite places it straddles equally (the weights of average ranks), instead of letting the candidates'
        order pick some of them. Without ties this is the textbook top-``n_e`` selection.

        :param returns: returns ``(n,)``.
        :return: normalised weights ``(n,)``.
        """
        n, n_e = returns.shape[0], self.n_elite(returns.shape[0])
        order = np.argsort(-returns, kind="stable")
        w = np.empty(n)
        w[order] = tie_average(returns[order], np.where(np.arange(n) < n_e, 1.0 / n_e, 0.0))
        return w

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        w = self.sample_weights(returns)
        fitted = type(self.dist).fit(thetas, w, unbiased=self.unbiased_fit)
        alpha = self.smoothing
        noise = self.extra_noise * self.sigma0**2 * self.noise_decay**self.generation
        mean = (1.0 - alpha) * fitted.mean + alpha * self.dist.mean
        if isinstance(self.dist, DiagGaussian):
            var = (1.0 - alpha) * fitted.std**2 + alpha * self.dist.std**2 + noise  # (no d x d matrix)
            self.dist = DiagGaussian(mean, np.sqrt(np.maximum(var, 1e-300)))
        else:
            cov = (1.0 - alpha) * fitted.cov + alpha * self.dist.cov + noise * np.eye(self.dim)
            self.dist = Gaussian(mean, cov=cov)
        return {"effective_samples": float(1.0 / np.sum(w**2)), "extra_noise": noise}
