"""Reward-weighted regression / success matching (Peters & Schaal 2007; Kober & Peters 2009)."""

from __future__ import annotations

import numpy as np

from sb3_policysearch.search.cem import CEMOptimizer
from sb3_policysearch.search.utils import exponential_weights

__all__ = ["RWROptimizer"]


class RWROptimizer(CEMOptimizer):
    """EM-based policy search: the moment projection of the reward-weighted sample distribution.

    The lecture's "Success Matching": turn returns into improper probabilities of success with the exponential
    transformation ``w_i ∝ exp(beta * (R_i - max R) / (max R - min R))`` (``beta`` sets how greedy the matching
    is) and refit the Gaussian by weighted maximum likelihood, the M-step ``argmin_pi KL(p_w || pi)`` (REPS
    solves the information projection instead and bounds its step; here ``beta`` is the step size). The refit
    is CEM's with soft weights instead of a hard elite set, so RWR shares CEM's smoothing and decaying extra
    noise, without which the weighted fit shrinks the variance before the mean arrives.

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation (default as CEM).
    :param diagonal: diagonal covariance (None: above ``FULL_COVARIANCE_MAX_DIM`` dimensions).
    :param beta: temperature of the exponential transformation (on returns scaled to ``[0, 1]``).
    :param smoothing: weight kept on the previous distribution.
    :param extra_noise: decaying extra variance, in units of ``sigma_0^2``.
    :param noise_decay: per-generation decay of the extra noise.
    """

    name = "rwr"
    unbiased_fit = True
    state_attributes = (*CEMOptimizer.state_attributes, "beta")

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        diagonal: bool | None = None,
        beta: float = 5.0,
        smoothing: float = 0.0,
        extra_noise: float = 0.3,
        noise_decay: float = 0.98,
    ):
        super().__init__(
            dim,
            mean=mean,
            sigma=sigma,
            seed=seed,
            population_size=population_size,
            diagonal=diagonal,
            elite_fraction=1.0,
            smoothing=smoothing,
            extra_noise=extra_noise,
            noise_decay=noise_decay,
        )
        if beta <= 0:
            raise ValueError(f"beta must be > 0, got {beta}")
        self.beta = float(beta)

    def sample_weights(self, returns: np.ndarray) -> np.ndarray:
        """Normalised success probabilities ``exp(beta (R - max R) / (max R - min R))``.

        :param returns: returns ``(n,)``.
        :return: weights ``(n,)`` summing to one (uniform when all returns are equal).
        """
        return exponential_weights(returns, self.beta)
