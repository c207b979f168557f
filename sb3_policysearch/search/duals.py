"""Dual problems of the information-theoretic updates, solved once here for every optimizer.

* :func:`solve_reps_dual`: sample-based REPS (Peters et al. 2010; Daniel, Neumann & Peters 2012)
  ``max_p sum_i p_i R_i  s.t.  KL(p || u) <= epsilon``, whose dual in the temperature ``eta`` is

  ``g(eta) = eta * epsilon + max R + eta * log sum_i u_i exp((R_i - max R) / eta)``

  with optimal weights ``p_i ∝ u_i exp(R_i / eta)``.
* :func:`solve_more_dual`: MORE (Abdolmaleki et al. 2015): the same objective with the entropy bound
  ``H(pi) >= beta`` and a quadratic surrogate of the return, solved in closed form for ``(eta, omega)``.
* :func:`interpolate_to_bounds`: move a fitted Gaussian back towards the old one until ``KL(new || old) <=
  epsilon`` and ``H(new) >= H(old) - gamma`` hold exactly (the sample-based weights bound the KL of the weights,
  not of the fitted Gaussian).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian
from sb3_policysearch.search.linalg import gaussian_kl

__all__ = [
    "MoreSolution",
    "RepsSolution",
    "interpolate_to_bounds",
    "largest_feasible_step",
    "more_closed_form",
    "more_dual",
    "more_eta_lower_bound",
    "reps_dual",
    "solve_more_dual",
    "solve_reps_dual",
]

_LOG_ETA_MIN, _LOG_ETA_MAX = np.log(1e-8), np.log(1e8)


def _log_sum_exp_weights(r: np.ndarray, log_u: np.ndarray, eta: float) -> tuple[float, np.ndarray]:
    """``log sum_i u_i exp(r_i / eta)`` (with ``r <= 0``) and the normalised weights ``p_i``."""
    z = log_u + r / eta
    zmax = float(np.max(z))
    e = np.exp(z - zmax)
    s = float(np.sum(e))
    return zmax + float(np.log(s)), e / s


def reps_dual(eta: float, returns: np.ndarray, epsilon: float, log_u: np.ndarray | None = None) -> tuple[float, float]:
    """The REPS dual ``g(eta)`` and its derivative ``dg/deta``.

    :param eta: temperature ``> 0``.
    :param returns: returns ``(n,)`` (any scale; shifted by their max internally).
    :param epsilon: KL bound.
    :param log_u: log of the normalised base weights ``u`` (default uniform).
    :return: ``(g, dg/deta)``; ``dg/deta = epsilon - KL(p || u)``.
    """
    r = returns - np.max(returns)
    log_u = np.full(r.shape[0], -np.log(r.shape[0])) if log_u is None else log_u
    lse, p = _log_sum_exp_weights(r, log_u, eta)
    g = eta * epsilon + float(np.max(returns)) + eta * lse
    grad = epsilon + lse - float(p @ r) / eta
    return g, grad


@dataclass
class RepsSolution:
    """Solution of the REPS dual.

    :param eta: optimal temperature (in the units of the returns passed in).
    :param weights: normalised sample weights ``p_i``.
    :param kl: ``KL(p || u)`` of the weights (``<= epsilon`` up to the root tolerance).
    """

    eta: float
    weights: np.ndarray
    kl: float


def _weights_kl(p: np.ndarray, log_u: np.ndarray) -> float:
    mask = p > 0
    return float(np.sum(p[mask] * (np.log(p[mask]) - log_u[mask])))


def solve_reps_dual(
    returns: np.ndarray,
    epsilon: float,
    log_u: np.ndarray | None = None,
    eta_init: float | None = None,
) -> RepsSolution:
    """Minimise the REPS dual, scale-free and warm-started.

    The returns are divided by their standard deviation (the weights are invariant to the return scale, so
    ``eta`` is found in those units and scaled back), and ``dg/deta = epsilon - KL(p_eta || u) = 0`` is solved
    by bracketed root finding on ``log eta`` around ``eta_init``. When even the greedy limit stays inside the
    bound, the smallest ``eta`` is taken.

    :param returns: returns ``(n,)``; not modified.
    :param epsilon: KL bound ``> 0``.
    :param log_u: log of normalised base weights (importance weights of reused samples), default uniform.
    :param eta_init: previous solution, for the warm start (in return units).
    :return: the solution.
    """
    r = np.asarray(returns, dtype=np.float64)
    n = r.shape[0]
    log_u = np.full(n, -np.log(n)) if log_u is None else np.asarray(log_u, dtype=np.float64)
    scale = float(np.std(r))
    if scale <= 1e-12 * max(1.0, float(np.max(np.abs(r)))):  # all returns equal: keep the base weights
        return RepsSolution(
            eta=float("inf"), weights=np.exp(log_u - np.max(log_u)) / np.sum(np.exp(log_u - np.max(log_u))), kl=0.0
        )
    rn = (r - np.max(r)) / scale

    def h(log_eta: float) -> float:  # dg/deta = epsilon - KL, increasing in eta
        _, p = _log_sum_exp_weights(rn, log_u, float(np.exp(log_eta)))
        return epsilon - _weights_kl(p, log_u)

    if h(_LOG_ETA_MIN) >= 0:
        log_eta = _LOG_ETA_MIN
    else:
        x0 = (
            np.clip(np.log(eta_init / scale), _LOG_ETA_MIN, _LOG_ETA_MAX) if eta_init and np.isfinite(eta_init) else 0.0
        )
        lo, hi = x0 - 0.5, x0 + 0.5
        while h(lo) > 0 and lo > _LOG_ETA_MIN:
            lo = max(lo - 2.0, _LOG_ETA_MIN)
        while h(hi) < 0 and hi < _LOG_ETA_MAX:
            hi = min(hi + 2.0, _LOG_ETA_MAX)
        log_eta = hi if h(hi) < 0 else float(scipy.optimize.brentq(h, lo, hi, xtol=1e-12, rtol=1e-10))
    eta = float(np.exp(log_eta))
    _, p = _log_sum_exp_weights(rn, log_u, eta)
    return RepsSolution(eta=eta * scale, weights=p, kl=_weights_kl(p, log_u))


def _interpolate(old: Gaussian | DiagGaussian, new: Gaussian | DiagGaussian, t: float) -> Gaussian | DiagGaussian:
    mean = old.mean + t * (new.mean - old.mean)
    if isinstance(old, DiagGaussian) and isinstance(new, DiagGaussian):
        return DiagGaussian(mean, np.sqrt((1 - t) * old.std**2 + t * new.std**2))
    return Gaussian(mean, cov=(1 - t) * old.cov + t * new.cov)


def interpolate_to_bounds(
    old: Gaussian | DiagGaussian,
    new: Gaussian | DiagGaussian,
    epsilon: float | None,
    gamma: float | None = None,
    tol: float = 1e-6,
) -> tuple[Gaussian | DiagGaussian, float]:
    """The largest step ``t in [0, 1]`` along ``mu_t = mu + t (mu' - mu)``, ``Sigma_t = (1-t) Sigma + t Sigma'``
    with ``KL(pi_t || old) <= epsilon`` and ``H(pi_t) >= H(old) - gamma``.

    ``KL(pi_t || old)`` is convex in ``t`` and zero at ``t = 0``; ``H(pi_t)`` is concave (``log det`` of a
    linear path); so both feasible sets are intervals ``[0, t_max]`` and bisection finds their end.

    :param old: the current distribution.
    :param new: the fitted distribution.
    :param epsilon: KL bound, or None for none.
    :param gamma: bound on the entropy loss, or None for none.
    :param tol: bisection tolerance on ``t``.
    :return: the distribution taken and its ``t``.
    """
    h_min = None if gamma is None else old.entropy() - gamma

    def feasible(g: Gaussian | DiagGaussian) -> bool:
        if epsilon is not None and g.kl(old) > epsilon:
            return False
        return h_min is None or g.entropy() >= h_min

    if feasible(new):
        return new, 1.0
    t = largest_feasible_step(lambda t: feasible(_interpolate(old, new, t)), tol)
    return _interpolate(old, new, t), t


def largest_feasible_step(feasible: Callable[[float], bool], tol: float = 1e-6) -> float:
    """Bisection for the end of a feasible interval ``[0, t_max]`` in ``[0, 1]`` (``t = 0`` feasible).

    :param feasible: whether the step ``t`` meets the bounds.
    :param tol: tolerance on ``t``.
    :return: a feasible ``t`` within ``tol`` of ``t_max``.
    """
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return lo


@dataclass
class MoreSolution:
    """Solution of the MORE dual in whitened coordinates (old distribution ``N(0, I)``).

    :param eta: KL multiplier.
    :param omega: entropy multiplier.
    :param mean: new mean (whitened).
    :param cov: new covariance (whitened).
    """

    eta: float
    omega: float
    mean: np.ndarray
    cov: np.ndarray


def more_closed_form(quad: np.ndarray, lin: np.ndarray, eta: float, omega: float) -> tuple[np.ndarray, np.ndarray]:
    """The MORE update in whitened coordinates (Abdolmaleki et al. 2015, the lecture's "Fit Return Function"):
    precision ``F = (eta I - 2 A) / (eta + omega)``, linear part ``f = a / (eta + omega)``.

    :param quad: surrogate ``A``.
    :param lin: surrogate ``a``.
    :param eta: KL multiplier (``eta I - 2 A`` must be positive definite).
    :param omega: entropy multiplier.
    :return: the new mean ``F^-1 f`` and covariance ``F^-1``.
    """
    d = lin.shape[0]
    chol = np.linalg.cholesky((eta * np.eye(d) - 2.0 * quad) / (eta + omega))
    inv_chol = scipy.linalg.solve_triangular(chol, np.eye(d), lower=True)
    cov = inv_chol.T @ inv_chol
    return cov @ (lin / (eta + omega)), 0.5 * (cov + cov.T)


def more_dual(
    eta: float, omega: float, quad: np.ndarray, lin: np.ndarray, epsilon: float, entropy_bound: float | None
) -> tuple[float, np.ndarray]:
    """The MORE dual ``g(eta, omega)`` and its gradient, in whitened coordinates.

    ``g = eta eps - omega beta + (eta + omega) log Z``, ``Z = ∫ N(z|0,I)^(eta/(eta+omega)) exp(R(z)/(eta+omega))``,
    which for the quadratic surrogate is

    ``g = eta eps - omega beta - eta d log(2 pi) / 2 + (eta + omega) (d log(2 pi) - log|F| + f' F^-1 f) / 2``

    (the constant ``a0`` dropped), with gradient ``(eps - KL(pi* || pi_old), H(pi*) - beta)``.

    :param eta: KL multiplier.
    :param omega: entropy multiplier (0 when there is no entropy bound).
    :param quad: surrogate ``A``.
    :param lin: surrogate ``a``.
    :param epsilon: KL bound.
    :param entropy_bound: lower bound ``beta`` on the new entropy (whitened), or None.
    :return: ``(g, grad)``; ``g = inf`` where ``eta I - 2A`` is not positive definite.
    """
    d = lin.shape[0]
    beta = 0.0 if entropy_bound is None else entropy_bound
    try:
        chol = np.linalg.cholesky((eta * np.eye(d) - 2.0 * quad) / (eta + omega))
    except np.linalg.LinAlgError:
        return float("inf"), np.array([-1.0, 0.0])
    f = lin / (eta + omega)
    v = scipy.linalg.solve_triangular(chol, f, lower=True)
    log_det_f = 2.0 * float(np.sum(np.log(np.diag(chol))))
    log2pi = float(np.log(2.0 * np.pi))
    g = eta * epsilon - omega * beta - 0.5 * eta * d * log2pi + 0.5 * (eta + omega) * (d * log2pi - log_det_f + v @ v)
    mean, cov = more_closed_form(quad, lin, eta, omega)
    kl = gaussian_kl(mean, np.linalg.cholesky(cov), np.zeros(d), np.ones(d))
    entropy = 0.5 * (d * (log2pi + 1.0) - log_det_f)
    return g, np.array([epsilon - kl, (entropy - beta) if entropy_bound is not None else 0.0])


def more_eta_lower_bound(quad: np.ndarray) -> float:
    """Smallest ``eta`` for which ``eta I - 2 A`` is positive definite (plus a relative margin).

    :param quad: surrogate ``A``.
    :return: the bound (``>= 1e-10``).
    """
    top = float(np.linalg.eigvalsh(2.0 * quad)[-1])
    return max(top * (1.0 + 1e-6) + 1e-10, 1e-10)


def solve_more_dual(
    quad: np.ndarray,
    lin: np.ndarray,
    epsilon: float,
    entropy_bound: float | None,
    init: tuple[float, float] | None = None,
) -> MoreSolution:
    """Minimise the MORE dual over ``eta > eta_min`` (``eta I - 2A`` positive definite) and ``omega >= 0``.

    L-BFGS-B with the analytic gradient, warm-started from the previous ``(eta, omega)``; ``eta``'s lower
    bound comes from the eigenvalues of ``2A``, so the new precision is positive definite by construction and
    the model is never clipped.

    :param quad: surrogate ``A`` (whitened).
    :param lin: surrogate ``a`` (whitened).
    :param epsilon: KL bound.
    :param entropy_bound: lower bound on the new (whitened) entropy, or None.
    :param init: previous ``(eta, omega)``.
    :return: the solution.
    """
    eta_min = more_eta_lower_bound(quad)
    eta0, omega0 = init if init is not None else (1.0, 1.0)
    x0 = np.array([max(eta0, 2.0 * eta_min, 1e-6), omega0 if entropy_bound is not None else 0.0])
    bounds = [(eta_min, 1e10), (0.0, 1e10 if entropy_bound is not None else 0.0)]
    res = scipy.optimize.minimize(
        lambda x: more_dual(x[0], x[1], quad, lin, epsilon, entropy_bound),
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={"maxiter": 500, "ftol": 1e-14, "gtol": 1e-10},
    )
    eta, omega = float(res.x[0]), float(res.x[1])
    mean, cov = more_closed_form(quad, lin, eta, omega)
    return MoreSolution(eta=eta, omega=omega, mean=mean, cov=cov)
