"""Episodic REPS (Peters, Muelling & Altun 2010; Daniel, Neumann & Peters 2012)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sb3_policysearch.search.base import SearchOptimizer
from sb3_policysearch.search.duals import (
    interpolate_to_bounds,
    solve_reps_dual,
    solve_reps_dual_with_values,
    weights_kl,
)
from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.utils import copy_history, load_history, mixture_log_weights

__all__ = ["REPSOptimizer"]


class REPSOptimizer(SearchOptimizer):
    """Relative entropy policy search over a Gaussian search distribution.

    Update (the lecture's "Exact Information Geometric Updates" with a sample-based solution):

    1. weights ``p_i ∝ u_i exp(R_i / eta)`` from the REPS dual (:func:`~sb3_policysearch.search.duals.solve_reps_dual`),
       ``u_i`` uniform, or importance weights ``pi_old(theta_i) / q(theta_i)`` when samples of the last
       ``n_reuse`` generations are reused (``q`` the mixture of the distributions that drew them);
    2. weighted maximum-likelihood fit of the Gaussian (full or diagonal, unbiased weighted covariance);
    3. the sample-based KL bound does not bound the fitted Gaussian, so the fit is moved back towards the old
       distribution until ``KL(new || old) <= epsilon`` (and, with ``entropy_loss``, ``H(new) >= H(old) -
       entropy_loss``) hold exactly (:func:`~sb3_policysearch.search.duals.interpolate_to_bounds`).

    ``train/kl`` logs the KL of the Gaussian actually taken; ``kl_weights`` the KL of the sample weights.

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation (default ``max(16, 2 d)``).
    :param diagonal: diagonal covariance (None: above ``FULL_COVARIANCE_MAX_DIM`` dimensions).
    :param epsilon: KL bound per update.
    :param entropy_loss: bound ``gamma`` on the entropy loss per update (None: no bound). Without it the weighted
        fit shrinks the covariance too fast (the lecture: "reduces variance too quickly"): on a 10-d sphere REPS
        then stalls at ``f ~ 1e-1``; with 0.3 it reaches ``1e-8`` in about 6k evaluations. The default 0.1 is
        slower (about 16k there) but robust: with 0.3 full-covariance fits stall on some seeds of a 6-d
        quadratic of condition 10 (2 of 6), with 0.1 none do.
    :param n_reuse: earlier generations whose samples are reused (importance weighted).
    :param generation_offsets: returns compare only within a generation (common random numbers: each
        generation plays its own episode seeds): reused samples then get one value per generation in the dual
        (:func:`~sb3_policysearch.search.duals.solve_reps_dual_with_values`), so each generation keeps its
        share of the weight mass and candidates compete with those of their own generation.
    """

    name = "reps"
    state_attributes = (
        "epsilon",
        "entropy_loss",
        "n_reuse",
        "eta",
        "generation_offsets",
        "_dual",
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
        epsilon: float = 0.5,
        entropy_loss: float | None = 0.1,
        n_reuse: int = 2,
        generation_offsets: bool = False,
    ):
        super().__init__(dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, diagonal=diagonal)
        if epsilon <= 0 or (entropy_loss is not None and entropy_loss < 0) or n_reuse < 0:
            raise ValueError("epsilon must be > 0, entropy_loss >= 0 or None, n_reuse >= 0")
        self.epsilon = float(epsilon)
        self.entropy_loss = None if entropy_loss is None else float(entropy_loss)
        self.n_reuse = int(n_reuse)
        self.generation_offsets = bool(generation_offsets)
        self.eta: float | None = None
        self._dual: np.ndarray | None = None
        self._history: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    @staticmethod
    def default_population_size(dim: int) -> int:
        """``max(16, 2 d)``: a full-covariance fit needs more samples than dimensions.

        :param dim: search dimension.
        :return: population size.
        """
        return max(16, 2 * dim)

    def _make_dist(self, mean: np.ndarray, factor: np.ndarray) -> Gaussian | DiagGaussian:
        return DiagGaussian(mean, factor) if self.diagonal else Gaussian(mean, chol=factor)

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        old = self.dist
        factor = old.factor
        self._history.append((thetas.copy(), returns.copy(), old.mean.copy(), factor.copy()))
        self._history = self._history[-(self.n_reuse + 1) :]
        x = np.concatenate([h[0] for h in self._history])
        r = np.concatenate([h[1] for h in self._history])
        if len(self._history) > 1:  # multiple importance sampling, balance heuristic
            log_q = np.stack([self._make_dist(m, f).log_prob(x) for _, _, m, f in self._history])
            log_u = mixture_log_weights(old.log_prob(x), log_q)
        else:
            log_u = None
        n_gen = len(self._history)
        if self.generation_offsets and n_gen > 1:  # one value per generation: compare within generations
            scale = float(np.std(r))
            if scale <= 1e-12 * max(1.0, float(np.max(np.abs(r)))):
                return {}
            groups = np.repeat(np.arange(n_gen), [len(h[1]) for h in self._history])
            eta, weights, self._dual = solve_reps_dual_with_values(
                (r - r.mean()) / scale, np.eye(n_gen)[groups], self.epsilon, log_u, self._dual
            )
            self.eta = eta * scale
            kl_weights = weights_kl(weights, np.full(len(r), -np.log(len(r))) if log_u is None else log_u)
        else:
            sol = solve_reps_dual(r, self.epsilon, log_u, eta_init=self.eta)
            self.eta, weights, kl_weights = sol.eta, sol.weights, sol.kl
        fitted = type(old).fit(x, weights, unbiased=True)
        self.dist, t_mean, t_cov = interpolate_to_bounds(old, fitted, self.epsilon, self.entropy_loss)
        return {
            "eta": float(self.eta),
            "kl_weights": kl_weights,
            "kl_fitted": fitted.kl(old),
            "mean_step": t_mean,
            "cov_step": t_cov,
            "effective_samples": 1.0 / float(weights @ weights),
        }

    def _extra_state(self) -> dict[str, Any]:
        state = super()._extra_state()
        state["history"] = copy_history(self._history)
        return state

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        super()._load_extra_state(state)
        self._history = load_history(state)  # type: ignore[assignment]
