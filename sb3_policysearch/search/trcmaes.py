"""Trust-region CMA-ES: CMA-ES's updates as weighted maximum likelihood under moment-KL bounds.

The lecture ("Metric in Success Matching", after Abdolmaleki, Price, Lau, Reis & Neumann, GECCO 2017) writes
each moment of ``N(m, sigma^2 C)`` as the solution of

``max sum_i w_i log pi(x_i)  s.t.  KL(pi_old || pi) <= epsilon``

with the other moments held at their old values. Its stationary point interpolates the old moment and the
weighted-ML target, ``(eta old + target) / (eta + 1)``; writing ``t = 1 / (1 + eta)``, CMA-ES is the special case
of fixed ``t`` (``c_m = 1`` for the mean, ``c_1 + c_mu`` for the covariance) and the trust region chooses ``t``
per generation as the root of ``KL(t) = epsilon`` (:func:`~sb3_policysearch.search.duals.moment_kl_step`):

* mean (covariance fixed): target ``m + sigma y_w``; ``KL = t^2 |C^-1/2 y_w|^2 / 2``, so ``t`` has a closed form;
* shape (mean and step size fixed): target ``C + G`` with ``G`` CMA-ES's rank-one and rank-``mu`` terms (tutorial
  eq. 47, active weights allowed), ``C' = C + t G``; with ``l_j = 1 + t g_j`` and ``g_j`` the eigenvalues of
  ``C^-1/2 G C^-1/2``, ``KL(t) = sum_j (1 / l_j - 1 + log l_j) / 2``;
* step size (mean and shape fixed): the weighted-ML scale of the population shrinks ``sigma`` under selection as
  in EMNA (measured: a version built on it collapsed to condition 1e14 and ``sigma`` 1e-11 on a 10-d sphere), so
  the sample is CMA-ES's conjugate evolution path ``p_sigma`` (``N(0, I)`` in whitened coordinates under random
  selection), whose ML variance factor is ``s = |p_sigma|^2 / n``. The step moves ``log sigma^2`` by ``t``
  times ``log s``, linearised on the Wilson-Hilferty scale, ``3 (s^(1/3) - 1 + 2 / (9 n))``, where ``s`` is
  nearly Gaussian and centred: a bound cuts both tails alike, so ``log sigma`` does not drift under random
  selection (with ``log s`` itself its skewed tail drifted ``log sigma`` by +2.5 in 400 generations, and an
  arithmetic interpolation of the variance by -3.7). This rule is our derivation; the paper's own step-size rule
  was not available to us.

Shape and scale bound the larger of the two KL directions (``KL(old || new)`` and ``KL(new || old)``): the
moment-KL bound holds and the bound treats growing and shrinking alike. The paths, weights and learning-rate
constants are CMA-ES's (:class:`~sb3_policysearch.search.cmaes.CMAESOptimizer`). The default bounds are
``bound_scale`` (4) times the KL that CMA-ES's own fixed learning rates produce on a typical step under random
selection: a shape or step-size step of typical size passes at about twice CMA-ES's rate (the mean's rate is at
most CMA-ES's ``c_m = 1``), a large one (strong selection, a jump of a
discontinuous objective) is shortened. ``bound_scale=1`` suits noisy objectives (see ``docs/algorithms/cmaes.md``).

Returns that say nothing are handled as in CMA-ES (:mod:`sb3_policysearch.search.cmaes`): a generation of equal
returns changes nothing, ties share their rank weights, and the condition of ``C`` and the standard deviations
stay inside the bounds of :class:`~sb3_policysearch.search.base.StepSizeControl`.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from sb3_policysearch.search.cmaes import CMAESOptimizer
from sb3_policysearch.search.duals import moment_kl_step

__all__ = ["TRCMAESOptimizer", "scale_kl", "shape_kl"]


def shape_kl(g: np.ndarray, t: float) -> float:
    """The larger of ``KL(N(0, I) || N(0, I + t G))`` and ``KL(N(0, I + t G) || N(0, I))``, from the eigenvalues
    ``g`` of the whitened step ``G``: ``max(sum_j (1/l_j - 1 + log l_j), sum_j (l_j - 1 - log l_j)) / 2``, ``l_j = 1 +
    t g_j`` (each sum rises with ``t``, so does their maximum).

    :param g: eigenvalues of ``C^-1/2 G C^-1/2``.
    :param t: step.
    :return: the divergence (``inf`` once ``I + t G`` is not positive definite).
    """
    lam = 1.0 + t * g
    if np.any(lam <= 0.0):
        return float("inf")
    log_lam = np.log(lam)
    return float(0.5 * max(np.sum(1.0 / lam - 1.0 + log_lam), np.sum(lam - 1.0 - log_lam)))


def scale_kl(dim: int, log_r: float) -> float:
    """The larger of ``KL(N(0, S) || N(0, r S))`` and ``KL(N(0, r S) || N(0, S))`` in ``dim`` dimensions:
    ``dim (exp|log r| - 1 - |log r|) / 2``.

    :param dim: dimension.
    :param log_r: log variance ratio.
    :return: the divergence.
    """
    u = abs(log_r)
    return 0.5 * dim * float(np.expm1(u) - u)


class TRCMAESOptimizer(CMAESOptimizer):
    """Trust-region CMA-ES (see the module docstring for the three bounded updates).

    :param dim: search dimension.
    :param mean: initial mean.
    :param sigma: initial step size.
    :param seed: random seed.
    :param population_size: ``lambda`` (default ``4 + floor(3 ln n)``).
    :param active: active (negative) weights in the covariance target.
    :param separable: diagonal ``C``; ``None``: diagonal above ``FULL_COVARIANCE_MAX_DIM`` dimensions.
    :param restarts: IPOP restarts (see :class:`CMAESOptimizer`).
    :param epsilon_mean: KL bound of the mean step (default ``bound_scale * n / (2 mu_eff)``, the KL of CMA-ES's
        mean step ``c_m = 1`` under random selection).
    :param epsilon_cov: KL bound of the shape step (default ``bound_scale`` times the KL of CMA-ES's step
        ``c_1 + c_mu`` under random selection).
    :param epsilon_sigma: KL bound of the step-size step (default ``bound_scale (c_sigma / d_sigma)^2 / 2``, the
        KL of cumulative step-size adaptation's rate on a typical path).
    :param bound_scale: multiplier of the default bounds.
    """

    name = "trcmaes"
    state_attributes: ClassVar[tuple[str, ...]] = (
        *CMAESOptimizer.state_attributes,
        "epsilon_mean",
        "epsilon_cov",
        "epsilon_sigma",
        "bound_scale",
        "_user_bounds",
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
        epsilon_mean: float | None = None,
        epsilon_cov: float | None = None,
        epsilon_sigma: float | None = None,
        bound_scale: float = 4.0,
    ):
        for name, value in (
            ("epsilon_mean", epsilon_mean),
            ("epsilon_cov", epsilon_cov),
            ("epsilon_sigma", epsilon_sigma),
            ("bound_scale", bound_scale),
        ):
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive and finite, got {value}")
        self.bound_scale = float(bound_scale)
        self._user_bounds = (epsilon_mean, epsilon_cov, epsilon_sigma)
        super().__init__(
            dim,
            mean=mean,
            sigma=sigma,
            seed=seed,
            population_size=population_size,
            active=active,
            separable=separable,
            restarts=restarts,
        )

    def _set_constants(self) -> None:
        super()._set_constants()
        n, k = self.dim, self.bound_scale
        user_mean, user_cov, user_sigma = self._user_bounds
        # E|C^-1/2 y_w|^2 = n / mu_eff under random selection
        self.epsilon_mean = float(user_mean) if user_mean is not None else k * n / (2.0 * self.mu_eff)
        # KL(t) ~ t^2 |G_w|_F^2 / 4 for small steps; under random selection E|p p' - I|_F^2 = n^2 + n and the
        # rank-mu term's is (n^2 + n) sum_i w_i^2, so CMA-ES's step t = c_1 + c_mu has this KL on average:
        default_cov = k * (self.c_1**2 + self.c_mu**2 * float(np.sum(self.weights**2))) * (n**2 + n) / 4.0
        if self.separable:  # n diagonal entries instead of (n^2 + n) / 2 free ones
            default_cov *= 2.0 / (n + 1.0)
        self.epsilon_cov = float(user_cov) if user_cov is not None else default_cov
        default_sigma = k * (self.c_sigma / self.d_sigma) ** 2 / 2.0
        self.epsilon_sigma = float(user_sigma) if user_sigma is not None else default_sigma

    def _update(self, thetas: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        n, mean, sigma = self.dim, self.dist.mean, self.sigma
        y, w, y_w, mu_eff = self._selection(thetas, returns)
        inv_sqrt, _ = self._inv_sqrt()
        z_w = inv_sqrt * y_w if self.separable else inv_sqrt @ y_w

        # mean: KL(N(m, S) || N(m + t sigma y_w, S)) = t^2 |z_w|^2 / 2 <= epsilon_mean, a closed-form root
        step_norm2 = float(z_w @ z_w)
        t_mean = 1.0 if step_norm2 <= 2.0 * self.epsilon_mean else float(np.sqrt(2.0 * self.epsilon_mean / step_norm2))
        kl_mean = 0.5 * t_mean**2 * step_norm2

        # the paths see the selection's step y_w, not the bounded one (as CMA-ES with c_m < 1, tutorial eq. 43)
        norm_ps, h_sigma = self._update_paths(y_w, z_w, mu_eff)
        w_circ = self._rank_mu_weights(y, inv_sqrt, w)
        delta_h = (1.0 - h_sigma) * self.c_c * (2.0 - self.c_c)
        rate = self.c_1 + self.c_mu
        w_sum = float(np.sum(self.weights))
        # shape target C + G: CMA-ES's eq. 47 is C + (c_1 + c_mu) G
        if self.separable:
            g_step = (
                self.c_1 * (self.path_c**2 - (1.0 - delta_h) * self.c_diag)
                + self.c_mu * (w_circ @ (y**2) - w_sum * self.c_diag)
            ) / rate
            g_white = g_step / self.c_diag
        else:
            rank_mu = (y * w_circ[:, None]).T @ y
            g_step = (
                self.c_1 * (np.outer(self.path_c, self.path_c) - (1.0 - delta_h) * self.c_diag)
                + self.c_mu * (rank_mu - w_sum * self.c_diag)
            ) / rate
            g_step = 0.5 * (g_step + g_step.T)
            g_white = np.linalg.eigvalsh(inv_sqrt @ g_step @ inv_sqrt)
        g_min = float(np.min(g_white))
        t_cov_max = 1.0 if g_min > -1.0 else 0.999 / -g_min  # I + t G_w stays positive definite
        t_cov = moment_kl_step(lambda t: shape_kl(g_white, t), self.epsilon_cov, t_cov_max)
        kl_cov = shape_kl(g_white, t_cov)

        # step size: the path's ML variance factor s = |p_sigma|^2 / n on the Wilson-Hilferty scale
        log_s = 3.0 * ((norm_ps**2 / n) ** (1.0 / 3.0) - (1.0 - 2.0 / (9.0 * n)))
        t_sigma = moment_kl_step(lambda t: scale_kl(n, t * log_s), self.epsilon_sigma)
        ratio = float(np.exp(t_sigma * log_s))
        kl_sigma = scale_kl(n, t_sigma * log_s)

        # C stays symmetric positive definite with its condition held at max_condition (CMAESOptimizer._set_shape)
        self._set_shape(self.c_diag + t_cov * g_step)
        self.sigma = sigma * float(np.sqrt(ratio))
        self.dist.mean = mean + t_mean * sigma * y_w
        self._sync_dist()
        _, eigvals = self._inv_sqrt()
        return {
            "sigma": self.sigma,
            "h_sigma": h_sigma,
            "path_sigma_ratio": norm_ps / self.chi_n,
            "axis_ratio": float(np.sqrt(eigvals.max() / eigvals.min())),
            "t_mean": t_mean,
            "t_cov": t_cov,
            "t_cov_cmaes": rate,
            "t_sigma": t_sigma,
            "kl_mean": kl_mean,
            "kl_cov": kl_cov,
            "kl_sigma": kl_sigma,
        }
