"""Dual problems of the information-theoretic updates, solved once here for every optimizer.

* :func:`solve_reps_dual`: sample-based REPS (Peters et al. 2010; Daniel, Neumann & Peters 2012)
  ``max_p sum_i p_i R_i  s.t.  KL(p || u) <= epsilon``, whose dual in the temperature ``eta`` is

  ``g(eta) = eta * epsilon + max R + eta * log sum_i u_i exp((R_i - max R) / eta)``

  with optimal weights ``p_i ∝ u_i exp(R_i / eta)``.
* :func:`interpolate_to_bounds`: move a fitted Gaussian back towards the old one until ``KL(new || old) <=
  epsilon`` and ``H(new) >= H(old) - gamma`` hold exactly (the sample-based weights bound the KL of the weights,
  not of the fitted Gaussian).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize

from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian

__all__ = ["RepsSolution", "interpolate_to_bounds", "reps_dual", "solve_reps_dual"]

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
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if feasible(_interpolate(old, new, mid)):
            lo = mid
        else:
            hi = mid
    return _interpolate(old, new, lo), lo
