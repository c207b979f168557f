"""CMA-ES (Hansen & Ostermeier 2001; Hansen 2016, "The CMA Evolution Strategy: A Tutorial", arXiv:1604.00772).

Equation numbers below refer to the tutorial's Appendix A ("Algorithm Summary").

Returns that say little or nothing (flat, tied, purely random or heavy-tailed returns), here and in the other
ranking-based optimizers (TR-CMA-ES, xNES, SNES):

* a generation of equal returns ranks nothing: :class:`~sb3_policysearch.search.base.SearchOptimizer` keeps the
  distribution and every path unchanged and counts it for ``stop()``'s ``flatfitness``;
* ties: :func:`.tie_average` gives tied candidates the mean of the rank weights they span, so the sampling order
  among equal returns carries no weight;
* bounds (the shared :class:`~sb3_policysearch.search.base.StepSizeControl`, applied in CMA-ES's own
  parametrisation ``sigma^2 C``): the condition of ``C`` is held at ``max_condition`` (pycma's
  ``tolconditioncov``) and every standard deviation ``sigma sqrt(eig C)`` within ``[min_std_ratio,
  max_std_ratio]`` times the initial step size, so that a run past its own ``stop()`` stays finite.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from sb3_policysearch.search.base import SearchOptimizer, default_population_size, resolve_diagonal
from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.linalg import bound_std, symmetrize
from sb3_policysearch.search.utils import tie_average

__all__ = ["CMAESOptimizer", "cma_weights"]


def cma_weights(population_size: int, dim: int, active: bool = True) -> tuple[np.ndarray, float, float, float]:
    """Recombination weights and learning rates of CMA-ES (tutorial eqs. 49-58).

    :param population_size: ``lambda`` (2 and 3 give ``mu_eff = 1`` and ``c_mu = 0``: rank-one update only).
    :param dim: ``n``.
    :param active: negative weights for the worse half (active CMA), else zeros there.
    :return: ``(weights, mu_eff, c_1, c_mu)``; ``weights`` sorted best first, the positive ones summing to one.
    """
    lam, n = int(population_size), int(dim)
    mu = lam // 2
    raw = np.log((lam + 1) / 2) - np.log(np.arange(1, lam + 1))  # eq. 49
    pos, neg = raw[:mu], raw[mu:]
    mu_eff = float(pos.sum() ** 2 / (pos**2).sum())
    c_1 = 2.0 / ((n + 1.3) ** 2 + mu_eff)  # eq. 57
    alpha_mu = 2.0
    c_mu = min(1.0 - c_1, alpha_mu * (mu_eff - 2.0 + 1.0 / mu_eff) / ((n + 2.0) ** 2 + alpha_mu * mu_eff / 2.0))  # 58
    weights = np.zeros(lam)
    weights[:mu] = pos / pos.sum()
    if active and neg.size and np.any(neg < 0):
        mu_eff_neg = float(neg.sum() ** 2 / (neg**2).sum())
        alpha_neg = 1.0 + 2.0 * mu_eff_neg / (mu_eff + 2.0)  # eq. 51
        if c_mu > 0:  # eqs. 50 and 52 bound the negative weights by c_mu; with lambda <= 3 (mu_eff = 1) c_mu = 0,
            # the rank-mu update is off and both bounds are infinite
            alpha_neg = min(alpha_neg, 1.0 + c_1 / c_mu, (1.0 - c_1 - c_mu) / (n * c_mu))
        weights[mu:] = alpha_neg * neg / np.abs(neg).sum()  # eq. 53
    return weights, mu_eff, c_1, c_mu


class CMAESOptimizer(SearchOptimizer):
    """Covariance matrix adaptation evolution strategy: ``N(m, sigma^2 C)``.

    Per generation, with the candidates ranked best first and ``y_i = (x_i - m) / sigma``:

    * mean: ``m += c_m sigma y_w``, ``y_w = sum_{i<=mu} w_i y_i`` (eqs. 39-41);
    * step size by cumulative step-size adaptation: ``p_sigma = (1 - c_sigma) p_sigma + sqrt(c_sigma (2 - c_sigma)
      mu_eff) C^-1/2 y_w``, ``sigma *= exp(c_sigma / d_sigma (|p_sigma| / E|N(0, I)| - 1))`` (eqs. 43-44);
    * covariance: rank-one update with the evolution path ``p_c`` (stalled by ``h_sigma``) and rank-``mu``
      update, with negative weights for the worse half under ``active`` (eqs. 45-47).

    Defaults follow the tutorial (population ``4 + floor(3 ln n)``, logarithmic weights), which pycma also uses.
    ``separable=True`` restricts ``C`` to its diagonal (sep-CMA-ES, Ros & Hansen 2008: learning rates scaled by
    ``(n + 2) / 3``); the default ``None`` chooses it above
    :data:`~sb3_policysearch.search.base.FULL_COVARIANCE_MAX_DIM` dimensions (with a notice), where a full ``C``
    costs ``O(n^3)`` per generation.

    Returns that say little (see the module docstring): a generation of equal returns leaves mean, step size,
    covariance and paths unchanged; tied candidates share their rank weights (:func:`.tie_average`), and the path
    normalisation ``mu_eff`` is then that of the weights actually used (``1 / sum w_i^2``), so that ``sqrt(mu_eff)
    C^-1/2 y_w`` stays ``N(0, I)`` under random selection. The condition of ``C`` is held at ``max_condition``
    and every standard deviation ``sigma sqrt(eig C)`` within ``[min_std_ratio, max_std_ratio]`` times the
    initial step size (:class:`~sb3_policysearch.search.base.StepSizeControl`), so a run past :meth:`stop` stays
    finite.

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial step size.
    :param seed: random seed.
    :param population_size: ``lambda`` (``>= 2``; 2 and 3 give the rank-one update only, as ``c_mu = 0``).
    :param active: active covariance update (negative weights).
    :param separable: diagonal ``C``; ``None``: diagonal above ``FULL_COVARIANCE_MAX_DIM`` dimensions.
    :param restarts: IPOP-CMA-ES (Auger & Hansen 2005): when :meth:`stop` names a criterion, restart from the
        initial mean and step size with twice the population (``tell`` then logs ``restarted = 1``).
    """

    name = "cmaes"
    state_attributes: ClassVar[tuple[str, ...]] = (
        "active",
        "separable",
        "sigma",
        "path_sigma",
        "path_c",
        "c_diag",
        "return_history",
        "restarts",
        "n_restarts",
        "_initial",
    )

    def __init__(
        self,
        dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        active: bool = True,
        separable: bool | None = None,
        restarts: bool = False,
    ):
        separable = resolve_diagonal(dim, separable, type(self).__name__)
        super().__init__(dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, diagonal=separable)
        self.active, self.separable = bool(active), bool(separable)
        self.restarts, self.n_restarts = bool(restarts), 0
        self._initial = (self.dist.mean.copy(), float(sigma))
        self.sigma = float(sigma)
        self.path_sigma, self.path_c = np.zeros(dim), np.zeros(dim)
        # C as a matrix (full) or its diagonal (separable)
        self.c_diag: np.ndarray = np.ones(dim) if self.separable else np.eye(dim)
        # (best, worst) return of recent generations, for the tolfun criterion of stop()
        self.return_history: list[tuple[float, float]] = []
        self._eig: tuple[np.ndarray, np.ndarray] | None = None
        self._set_constants()

    @staticmethod
    def default_population_size(dim: int) -> int:
        """``4 + floor(3 ln n)`` (tutorial eq. 48).

        :param dim: search dimension.
        :return: population size.
        """
        return default_population_size(dim)

    def _set_constants(self) -> None:
        n = self.dim
        self.weights, self.mu_eff, c_1, c_mu = cma_weights(self.population_size, n, self.active)
        if self.separable:  # Ros & Hansen 2008: faster learning of the n diagonal entries
            c_1, c_mu = min(1.0, c_1 * (n + 2) / 3), min(1.0, c_mu * (n + 2) / 3)
            if c_1 + c_mu > 1.0:
                c_1, c_mu = c_1 / (c_1 + c_mu), c_mu / (c_1 + c_mu)
        self.c_1, self.c_mu = c_1, c_mu
        mu_eff = self.mu_eff
        self.c_c = (4.0 + mu_eff / n) / (n + 4.0 + 2.0 * mu_eff / n)  # eq. 56
        self.c_sigma = (mu_eff + 2.0) / (n + mu_eff + 5.0)  # eq. 55
        self.d_sigma = 1.0 + 2.0 * max(0.0, np.sqrt((mu_eff - 1.0) / (n + 1.0)) - 1.0) + self.c_sigma  # eq. 55
        self.chi_n = np.sqrt(n) * (1.0 - 1.0 / (4.0 * n) + 1.0 / (21.0 * n**2))

    def _inv_sqrt(self) -> tuple[np.ndarray, np.ndarray]:
        """``C^-1/2`` (or its diagonal) and the eigenvalues of ``C``, cached until ``C`` changes (one
        eigendecomposition per generation, shared by the update, its statistics and :meth:`stop`)."""
        if self._eig is None:
            self._eig = self._decompose(self.c_diag)
        return self._eig

    def _decompose(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(C^-1/2, eigenvalues of C)`` of a covariance (its diagonal when separable).

        :param c: ``C``.
        :return: the pair cached by :meth:`_inv_sqrt`.
        """
        if self.separable:
            return 1.0 / np.sqrt(np.maximum(c, 1e-300)), c
        eigvals, basis = np.linalg.eigh(c)
        eigvals = np.maximum(eigvals, 1e-300)
        return (basis / np.sqrt(eigvals)) @ basis.T, eigvals

    def _set_shape(self, c: np.ndarray) -> None:
        """Take ``c`` as the new ``C``, its condition held at ``max_condition`` (the eigenvalues below ``max eig /
        max_condition`` raised to it, :func:`~sb3_policysearch.search.linalg.bound_std` on ``sqrt(eig C)``), and
        cache its decomposition. A non-finite ``c`` is refused and ``C`` kept.

        :param c: the updated ``C`` (its diagonal when separable).
        """
        if not np.all(np.isfinite(c)):
            return
        if self.separable:
            eigvals, basis = np.maximum(c, 0.0), None
        else:
            eigvals, basis = np.linalg.eigh(symmetrize(c))
            eigvals = np.maximum(eigvals, 0.0)
        bounded, _ = bound_std(np.sqrt(eigvals), 0.0, np.inf, self.max_condition)
        if bounded is not None or basis is None:
            eigvals = eigvals if bounded is None else bounded**2
            c = eigvals if basis is None else (basis * eigvals) @ basis.T
        else:
            c = symmetrize(c)
        eigvals = np.maximum(eigvals, 1e-300)
        inv_sqrt = 1.0 / np.sqrt(eigvals) if basis is None else (basis / np.sqrt(eigvals)) @ basis.T
        self.c_diag, self._eig = c, (inv_sqrt, eigvals)

    def _bound_step_size(self) -> bool:
        """Clip ``sigma`` so that every standard deviation ``sigma sqrt(eig C)`` lies within ``[min_std_ratio,
        max_std_ratio] * sigma_0`` (the upper bound wins; with the condition of ``C`` held at ``max_condition``
        both hold); the base class calls it after every update.

        :return: whether ``sigma`` was clipped.
        """
        _, eigvals = self._inv_sqrt()
        lower = self.min_std_ratio * self.initial_std / float(np.sqrt(eigvals.min()))
        upper = self.max_std_ratio * self.initial_std / float(np.sqrt(eigvals.max()))
        sigma = float(min(max(self.sigma, lower), upper))
        if sigma == self.sigma:
            return False
        self.sigma = sigma
        self._sync_dist()
        return True

    def _sync_dist(self) -> None:
        mean = self.dist.mean
        if self.separable:
            self.dist = DiagGaussian(mean, self.sigma * np.sqrt(self.c_diag))
        else:
            self.dist = Gaussian(mean, cov=self.sigma**2 * self.c_diag)

    def _selection(self, thetas: np.ndarray, returns: np.ndarray) -> tuple[Any, ...]:
        """Check the population, rank it best first (ties shared, :func:`.tie_average`) and record the returns
        for :meth:`stop`'s ``tolfun``.

        :param thetas: the candidates.
        :param returns: their returns.
        :return: ``(y, w, y_w, mu_eff)``: steps ``(x_i - m) / sigma`` best first, covariance weights ``w_i``, the
            mean step ``y_w`` (eq. 41) and ``1 / sum w_i^2`` of its weights (eq. 43's ``mu_eff``).
        """
        if thetas.shape[0] != self.population_size:
            raise ValueError(
                f"{type(self).__name__} needs the whole population of {self.population_size} candidates per tell(), "
                f"got {thetas.shape[0]}"
            )
        order = np.argsort(-returns, kind="stable")  # best (largest return) first
        sorted_returns = returns[order]
        horizon = 10 + int(np.ceil(30 * self.dim / self.population_size))
        history = [*self.return_history, (float(sorted_returns[0]), float(sorted_returns[-1]))]
        self.return_history = history[-horizon:]
        y = (thetas[order] - self.dist.mean) / self.sigma
        w = tie_average(sorted_returns, self.weights)
        if w is self.weights:  # a strict ranking: the tutorial's weights
            mu = int(np.sum(w > 0))
            return y, w, w[:mu] @ y[:mu], self.mu_eff  # eq. 41
        w_mean = tie_average(sorted_returns, np.maximum(self.weights, 0.0))
        return y, w, w_mean @ y, 1.0 / float(np.sum(w_mean**2))

    def tell(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None = None) -> dict[str, float]:
        """Update from evaluated candidates (see :meth:`SearchOptimizer.tell`); with ``restarts``, restart (IPOP)
        when :meth:`stop` then names a criterion.

        :param thetas: the whole population ``(lambda, dim)``, as returned by :meth:`ask`.
        :param returns: their returns ``(lambda,)``; larger is better.
        :param contexts: must be None (not contextual).
        :return: statistics of the update, ``restarted = 1`` after a restart.
        """
        stats = super().tell(thetas, returns, contexts)
        stats["restarted"] = 0.0
        if self.restarts and self.stop():
            self.restart()
            stats["restarted"] = 1.0
        return stats

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        mean, sigma = self.dist.mean, self.sigma
        y, w, y_w, mu_eff = self._selection(thetas, returns)
        inv_sqrt, _ = self._inv_sqrt()
        c_inv_sqrt_y_w = inv_sqrt * y_w if self.separable else inv_sqrt @ y_w
        new_mean = mean + sigma * y_w  # eq. 42, c_m = 1
        norm_ps, h_sigma = self._update_paths(y_w, c_inv_sqrt_y_w, mu_eff)
        w_circ = self._rank_mu_weights(y, inv_sqrt, w)
        delta_h = (1.0 - h_sigma) * self.c_c * (2.0 - self.c_c)
        decay = 1.0 + self.c_1 * delta_h - self.c_1 - self.c_mu * float(np.sum(self.weights))
        if self.separable:  # eq. 47 on the diagonal
            new_c = decay * self.c_diag + self.c_1 * self.path_c**2 + self.c_mu * (w_circ @ (y**2))
        else:
            rank_mu = (y * w_circ[:, None]).T @ y
            new_c = decay * self.c_diag + self.c_1 * np.outer(self.path_c, self.path_c) + self.c_mu * rank_mu
        self._set_shape(new_c)
        self.sigma = sigma * float(np.exp(min(1.0, (self.c_sigma / self.d_sigma) * (norm_ps / self.chi_n - 1.0))))
        self.dist.mean = new_mean
        self._sync_dist()
        _, eigvals = self._inv_sqrt()
        return {
            "sigma": self.sigma,
            "h_sigma": h_sigma,
            "path_sigma_ratio": norm_ps / self.chi_n,
            "axis_ratio": float(np.sqrt(eigvals.max() / eigvals.min())),
        }

    def _update_paths(
        self, y_w: np.ndarray, c_inv_sqrt_y_w: np.ndarray, mu_eff: float | None = None
    ) -> tuple[float, float]:
        """Cumulate the evolution paths (eqs. 43 and 45).

        :param y_w: the weighted mean step ``sum w_i y_i`` of the selected candidates.
        :param c_inv_sqrt_y_w: ``C^-1/2 y_w``.
        :param mu_eff: ``1 / sum w_i^2`` of the weights of ``y_w`` (default: the tutorial's, without ties).
        :return: ``(|p_sigma|, h_sigma)``; ``h_sigma = 0`` stalls the rank-one path while ``|p_sigma|`` is large.
        """
        mu_eff = self.mu_eff if mu_eff is None else mu_eff
        self.path_sigma = (1.0 - self.c_sigma) * self.path_sigma + np.sqrt(
            self.c_sigma * (2.0 - self.c_sigma) * mu_eff
        ) * c_inv_sqrt_y_w  # eq. 43
        norm_ps = float(np.linalg.norm(self.path_sigma))
        g = self.generation + 1
        threshold = (1.4 + 2.0 / (self.dim + 1.0)) * self.chi_n
        h_sigma = float(norm_ps / np.sqrt(1.0 - (1.0 - self.c_sigma) ** (2 * g)) < threshold)
        self.path_c = (1.0 - self.c_c) * self.path_c + h_sigma * np.sqrt(
            self.c_c * (2.0 - self.c_c) * mu_eff
        ) * y_w  # eq. 45
        return norm_ps, h_sigma

    def _rank_mu_weights(self, y: np.ndarray, inv_sqrt: np.ndarray, w: np.ndarray | None = None) -> np.ndarray:
        """The rank-``mu`` weights ``w_i°``: negative weights rescaled by ``n / |C^-1/2 y_i|^2`` (eq. 46).

        :param y: steps ``(x_i - m) / sigma``, best first.
        :param inv_sqrt: ``C^-1/2`` (its diagonal when separable).
        :param w: the weights of the sorted candidates (default: the tutorial's, without ties).
        :return: ``(lambda,)`` weights.
        """
        w = self.weights if w is None else w
        w_circ = w.copy()
        negative = w < 0
        if self.active and np.any(negative):
            z = y[negative] * inv_sqrt if self.separable else y[negative] @ inv_sqrt.T
            w_circ[negative] = w[negative] * self.dim / np.maximum(np.sum(z**2, axis=1), 1e-300)
        return w_circ

    def stop(self, tol_x: float | None = None, tol_fun: float = 1e-11, max_condition: float | None = None) -> list[str]:
        """Termination criteria met by the current state, by pycma's names; empty while the search can go on.
        Beyond them the update loses its meaning, so a caller should stop or restart (the bounds of
        :class:`~sb3_policysearch.search.base.StepSizeControl` keep a run past them finite). Those of
        :meth:`SearchOptimizer.stop` (``nonfinite``, ``tolx``, ``tolupsigma``, ``flatfitness``), and:

        * ``tolx`` also when ``sigma sqrt(max C_ii) < tol_x``;
        * ``tolfun``: the returns of the last ``10 + 30 n / lambda`` generations span less than ``tol_fun``;
        * ``conditioncov``: the condition of ``C`` reached ``max_condition``;
        * ``tolupsigma`` also when ``sigma / sigma_0 > tol_up_sigma sqrt(max eig C)`` (pycma's own test: the step
          size grows while ``C`` shrinks).

        :param tol_x: smallest useful ``sigma * sqrt(max C_ii)`` (default ``tol_x``, ``1e-11``).
        :param tol_fun: smallest useful range of the returns over the last ``10 + 30 n / lambda`` generations.
        :param max_condition: largest condition number of ``C`` (default ``max_condition``, ``1e14``).
        :return: the names of the criteria met.
        """
        reasons = super().stop()
        if not (np.isfinite(self.sigma) and np.all(np.isfinite(self.c_diag))) or "nonfinite" in reasons:
            return ["nonfinite"]
        tol_x = self.tol_x if tol_x is None else tol_x
        max_condition = self.max_condition if max_condition is None else max_condition
        _, eigvals = self._inv_sqrt()
        diag = self.c_diag if self.separable else np.diag(self.c_diag)  # (the diagonal of the full C: O(n))
        eig_max = float(eigvals.max())
        if self.sigma * float(np.sqrt(np.max(diag))) < tol_x:
            reasons.append("tolx")
        horizon = 10 + int(np.ceil(30 * self.dim / self.population_size))
        if len(self.return_history) >= horizon:
            best, worst = zip(*self.return_history, strict=True)
            if max(best) - min(worst) < tol_fun:
                reasons.append("tolfun")
        if eig_max / float(eigvals.min()) >= max_condition * (1.0 - 1e-6):
            reasons.append("conditioncov")
        if self.sigma / self.initial_std > self.tol_up_sigma * np.sqrt(eig_max):
            reasons.append("tolupsigma")
        return list(dict.fromkeys(reasons))

    def restart(self) -> None:
        """IPOP restart (Auger & Hansen 2005): the initial mean and step size, fresh paths and covariance, twice the
        population (the best candidate so far is kept)."""
        mean, sigma = self._initial
        self.population_size *= 2
        self.n_restarts += 1
        self.sigma = sigma
        self.path_sigma, self.path_c = np.zeros(self.dim), np.zeros(self.dim)
        self.c_diag = np.ones(self.dim) if self.separable else np.eye(self.dim)
        self._eig = None
        self.return_history = []
        self.flat_generations = 0
        self.dist.mean = mean.copy()
        self._set_constants()
        self._sync_dist()

    def set_mean(self, mean: np.ndarray) -> None:
        """Move the mean (step size, covariance and paths unchanged).

        :param mean: new mean ``(dim,)``.
        """
        super().set_mean(mean)
        self._sync_dist()

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        super()._load_extra_state(state)
        self._eig = None
        self._set_constants()
