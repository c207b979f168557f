"""PI2-CMA (Stulp & Sigaud, ICML 2012, "Path Integral Policy Improvement with Covariance Matrix Adaptation")."""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sb3_policysearch.search.base import SearchOptimizer
from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.utils import check_returns, exponential_weights, returns_are_flat

__all__ = ["PI2CMAOptimizer"]


class PI2CMAOptimizer(SearchOptimizer):
    """PI2-CMA on episode returns: cost-weighted averaging of the candidates and covariance matrix adaptation.

    With ``P_k ∝ exp(-h (S_k - min S) / (max S - min S))``, cost ``S = -R``
    (:func:`~sb3_policysearch.search.utils.exponential_weights`): ``theta' = sum_k P_k theta_k`` and
    ``Sigma_new = sum_k P_k (theta_k - theta)(theta_k - theta)'`` around the *old* mean (the paper's covariance
    update, which, like CMA-ES's rank-mu update, keeps the variance while the mean is travelling), low-pass
    filtered, ``Sigma' = (1 - lambda) Sigma + lambda Sigma_new`` (Stulp & Sigaud 2013), and bounded below by
    ``min_std^2`` per direction.

    Per-time-step form (Theodorou, Buchli & Schaal 2010; Stulp & Sigaud 2012, Algorithm 1): given each
    candidate's per-step rewards (``tell(..., step_rewards=)``, cost ``c = -r``), time step ``i`` weights the
    candidates by their cost-to-go ``S_ik = sum_{j >= i} c_jk``, ``P_ik ∝ exp(-h (S_ik - min_k S_ik) / (max_k S_ik -
    min_k S_ik))``, and the per-step updates are averaged with the weights ``(N - i)``. Both the mean and the
    covariance are linear in the weights, so the update is the episodic one with ``P_k = sum_i (N - i) P_ik /
    sum_i (N - i)``. Rewards given only at the end reduce it to the episodic weighting of the total cost.

    Per-basis form (Stulp & Sigaud 2012, Algorithm 1, the parameter update of PI2 for movement primitives): given
    each parameter's activation ``g_ji`` at step ``i`` (``tell(..., activations=)``: a DMP weight acts through its
    basis function, ``psi_j(x_i) x_i``), parameter ``j`` averages the per-step updates with the weights
    ``(N - i) g_ji``: ``theta'_j = sum_k W_kj theta_kj``, ``W_kj = sum_i (N - i) g_ji P_ik / sum_i (N - i) g_ji``.
    A weight of an early basis function then follows the candidates that did well early in the episode, one of a
    late basis function those that did well late. The covariance keeps the time-averaged ``P_k`` (the paper's
    ``Sigma = sum_i (N - i) sum_k P_ik eps_k eps_k' / sum_i (N - i)``). Activations that are one everywhere (the
    parameters of a generic policy act at every step) give the per-time-step form.

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation (default ``max(10, 4 + floor(3 ln d))``).
    :param h: eliteness of the weighting.
    :param cov_learning_rate: ``lambda`` of the low-pass filter (1: the unfiltered update of the 2012 paper, which
        collapses on a 10-d sphere at f ~ 1.5 with the default population; 0.2 converges).
    :param min_std: lower bound on the standard deviation along every eigenvector (0: none).
    :param diagonal: keep a diagonal covariance (the same update on the diagonal only: ``Sigma_new = diag(sum_k P_k
        (theta_k - theta)^2)``); None: above ``FULL_COVARIANCE_MAX_DIM`` dimensions.

    Returns that say nothing: with all returns (and, per time step, all costs-to-go) equal the weights are uniform,
    and the update would still move the mean to the samples' average and refit the covariance to them, a random
    walk whose log-determinant drifts down (Jensen); such a generation keeps the distribution instead.
    """

    name = "pi2cma"
    state_attributes: ClassVar[tuple[str, ...]] = ("h", "cov_learning_rate", "min_std")

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        h: float = 10.0,
        cov_learning_rate: float = 0.2,
        min_std: float = 0.0,
        diagonal: bool | None = None,
    ):
        super().__init__(dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, diagonal=diagonal)
        if h <= 0 or not 0 < cov_learning_rate <= 1 or min_std < 0:
            raise ValueError("h must be > 0, cov_learning_rate in (0, 1] and min_std >= 0")
        self.h, self.cov_learning_rate, self.min_std = float(h), float(cov_learning_rate), float(min_std)
        self._step_rewards: np.ndarray | None = None
        self._activations: np.ndarray | None = None

    @staticmethod
    def default_population_size(dim: int) -> int:
        """``max(10, 4 + floor(3 ln d))``.

        :param dim: search dimension.
        :return: population size.
        """
        return max(10, 4 + int(np.floor(3.0 * np.log(max(dim, 1)))))

    def tell(
        self,
        thetas: np.ndarray,
        returns: np.ndarray,
        contexts: np.ndarray | None = None,
        *,
        step_rewards: np.ndarray | None = None,
        activations: np.ndarray | None = None,
    ) -> dict[str, float]:
        """Update from evaluated candidates (see :meth:`SearchOptimizer.tell`), per time step when given
        ``step_rewards``, per basis function when given ``activations`` too.

        :param thetas: the candidates ``(n, dim)``.
        :param returns: their returns ``(n,)``.
        :param contexts: not supported (PI2-CMA is not contextual).
        :param step_rewards: per-step rewards ``(n, T)`` of each candidate's episode (zeros after it ended; the
            mean over episodes when a candidate played several), whose rows sum to ``returns``.
        :param activations: each parameter's activation per step ``(dim, T_a)``, ``>= 0`` (steps beyond ``T_a``
            take its last column); needs ``step_rewards``.
        :return: update statistics.
        """
        if activations is not None:
            if step_rewards is None:
                raise ValueError("activations weight the per-time-step update: pass step_rewards too")
            activations = np.asarray(activations, dtype=np.float64)
            if activations.ndim != 2 or activations.shape[0] != self.dim or activations.shape[1] < 1:
                raise ValueError(f"activations must have shape (dim={self.dim}, n_steps), got {activations.shape}")
            if not (np.all(np.isfinite(activations)) and np.all(activations >= 0)):
                raise ValueError("activations must be finite and >= 0")
        if step_rewards is not None:
            step_rewards = np.asarray(step_rewards, dtype=np.float64)
            n = np.shape(thetas)[0]
            if step_rewards.ndim != 2 or step_rewards.shape[0] != n or step_rewards.shape[1] < 1:
                raise ValueError(f"step_rewards must have shape (n_candidates={n}, n_steps), got {step_rewards.shape}")
            if not np.all(np.isfinite(step_rewards)):
                raise ValueError("step_rewards contain NaN or inf: check the environment's rewards")
            returns = check_returns(returns, n)
            sums = step_rewards.sum(axis=1)
            if not np.allclose(sums, np.asarray(returns, dtype=np.float64), rtol=1e-9, atol=1e-9):
                raise ValueError("the rows of step_rewards must sum to the returns (pad ended episodes with zeros)")
        self._step_rewards, self._activations = step_rewards, activations
        try:
            return super().tell(thetas, returns, contexts)
        finally:
            self._step_rewards, self._activations = None, None

    def candidate_weights(self, returns: np.ndarray, step_rewards: np.ndarray | None = None) -> np.ndarray:
        """PI2's candidate probabilities: episodic ``P_k`` from the returns, or the ``(N - i)``-weighted average of
        the per-time-step ``P_ik`` from the cost-to-go.

        :param returns: returns ``(n,)``.
        :param step_rewards: per-step rewards ``(n, T)`` or None.
        :return: weights ``(n,)`` summing to one.
        """
        if step_rewards is None:
            return exponential_weights(returns, self.h)
        return self._step_weights(step_rewards) @ _time_weights(step_rewards.shape[1], normalized=True)

    def _step_weights(self, step_rewards: np.ndarray) -> np.ndarray:
        """``P_ik``: one weighting of the candidates per time step, by their cost-to-go ``S_ik`` (``(n, T)``)."""
        reward_to_go = np.cumsum(step_rewards[:, ::-1], axis=1)[:, ::-1]  # -S_ik
        return exponential_weights(reward_to_go, self.h)

    def parameter_weights(self, step_rewards: np.ndarray, activations: np.ndarray) -> np.ndarray:
        """The per-basis weights ``W_kj = sum_i (N - i) g_ji P_ik / sum_i (N - i) g_ji`` (class docstring); a
        parameter that is never active takes the time-averaged ``P_k``.

        :param step_rewards: per-step rewards ``(n, T)``.
        :param activations: ``(dim, T_a)``.
        :return: ``(n, dim)``, each column summing to one.
        """
        horizon = step_rewards.shape[1]
        if activations.shape[1] < horizon:
            pad = np.repeat(activations[:, -1:], horizon - activations.shape[1], axis=1)
            activations = np.concatenate([activations, pad], axis=1)
        time_weights = _time_weights(horizon, normalized=False)
        g = activations[:, :horizon] * time_weights[None, :]  # (dim, T): (N - i) g_ji
        p_steps = self._step_weights(step_rewards)  # (n, T)
        total = g.sum(axis=1)
        averaged = p_steps @ (time_weights / time_weights.sum())
        weights = np.tile(averaged[:, None], (1, g.shape[0]))
        active = total > 0
        weights[:, active] = (p_steps @ g[active].T) / total[active]
        return weights

    def _is_flat(self, returns: np.ndarray) -> bool:
        if self._step_rewards is None:
            return returns_are_flat(returns)
        return returns_are_flat(np.cumsum(self._step_rewards[:, ::-1], axis=1), axis=0)  # every cost-to-go

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        old = self.dist
        p = self.candidate_weights(returns, self._step_rewards)
        if self._activations is not None and self._step_rewards is not None:
            mean = np.sum(self.parameter_weights(self._step_rewards, self._activations) * thetas, axis=0)
        else:
            mean = p @ thetas
        steps = thetas - old.mean
        if isinstance(old, DiagGaussian):
            var = (1.0 - self.cov_learning_rate) * old.std**2 + self.cov_learning_rate * (p @ steps**2)
            var = np.maximum(var, max(self.min_std**2, 1e-300 + 1e-14 * float(var.max())))
            self.dist = DiagGaussian(mean, np.sqrt(var))
            return {"effective_samples": float(1.0 / np.sum(p**2))}
        new_cov = (steps * p[:, None]).T @ steps  # around the old mean
        cov = (1.0 - self.cov_learning_rate) * old.cov + self.cov_learning_rate * new_cov
        eigvals, basis = np.linalg.eigh(0.5 * (cov + cov.T))
        eigvals = np.maximum(eigvals, max(self.min_std**2, 1e-300 + 1e-14 * float(eigvals.max())))
        self.dist = Gaussian(mean, cov=(basis * eigvals) @ basis.T)
        return {"effective_samples": float(1.0 / np.sum(p**2))}


def _time_weights(horizon: int, normalized: bool) -> np.ndarray:
    """PI2's weights ``N - i`` of the time steps ``i = 0 .. N-1`` (summing to one when ``normalized``)."""
    weights = (horizon - np.arange(horizon)).astype(np.float64)
    return weights / weights.sum() if normalized else weights
