"""Dual problems of the information-theoretic updates, solved once here for every optimizer.

* :func:`solve_reps_dual`: sample-based REPS (Peters et al. 2010; Daniel, Neumann & Peters 2012)
  ``max_p sum_i p_i R_i  s.t.  KL(p || u) <= epsilon``, whose dual in the temperature ``eta`` is

  ``g(eta) = eta * epsilon + max R + eta * log sum_i u_i exp((R_i - max R) / eta)``

  with optimal weights ``p_i ∝ u_i exp(R_i / eta)``.
* :func:`solve_more_dual`: MORE (Abdolmaleki et al. 2015): the same objective with the entropy bound
  ``H(pi) >= beta`` and a quadratic surrogate of the return, solved in closed form for ``(eta, omega)``.
* :func:`more_mean_step`, :func:`more_cov_step`: CAS-MORE (Hüttenrauch & Neumann 2024): the same surrogate with
  separate KL bounds on the mean and on the covariance, each an exact one-dimensional root.
* :func:`interpolate_to_bounds`: move a fitted Gaussian back towards the old one until ``KL(new || old) <=
  epsilon`` and ``H(new) >= H(old) - gamma`` hold exactly (the sample-based weights bound the KL of the weights,
  not of the fitted Gaussian).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

from sb3_policysearch.search.gaussian import DiagGaussian, Gaussian

__all__ = [
    "MoreSolution",
    "RepsSolution",
    "contextual_reps_dual",
    "interpolate_to_bounds",
    "largest_feasible_step",
    "moment_kl_step",
    "more_closed_form",
    "more_cov_step",
    "more_dual",
    "more_eta_lower_bound",
    "more_mean_step",
    "project_steps",
    "reps_dual",
    "solve_more_dual",
    "solve_reps_dual",
    "solve_reps_dual_with_values",
    "weights_kl",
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


def weights_kl(p: np.ndarray, log_u: np.ndarray) -> float:
    """``KL(p || u)`` of normalised sample weights against base weights given by their logs.

    :param p: weights ``(n,)`` summing to one.
    :param log_u: log of the normalised base weights ``(n,)``.
    :return: the KL in nats.
    """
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
        return epsilon - weights_kl(p, log_u)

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
    return RepsSolution(eta=eta * scale, weights=p, kl=weights_kl(p, log_u))


def contextual_reps_dual(
    params: np.ndarray, returns: np.ndarray, phi: np.ndarray, epsilon: float, log_u: np.ndarray | None = None
) -> tuple[float, np.ndarray]:
    """Dual of contextual REPS with a context value baseline ``V(c) = v' phi(c)``, over samples with base
    weights ``u`` (uniform, or importance weights of reused samples):

    ``g(eta, v) = eta eps + v' phi_bar + eta log sum_i u_i exp((R_i - v' phi_i) / eta)``, ``phi_bar = sum_i u_i
    phi_i``; gradient ``(eps + log(...) - sum_i p_i A_i / eta,  phi_bar - sum_i p_i phi_i)``, ``A_i = R_i - v'
    phi_i``, ``p_i ∝ u_i exp(A_i / eta)``.

    :param params: ``[log eta, v]``.
    :param returns: returns ``(n,)`` (normalised).
    :param phi: context features ``(n, f)``.
    :param epsilon: expected-KL bound.
    :param log_u: log of the normalised base weights (default uniform).
    :return: ``(g, grad)`` with the ``eta`` entry taken with respect to ``log eta``.
    """
    n = returns.shape[0]
    log_u = np.full(n, -np.log(n)) if log_u is None else log_u
    u = np.exp(log_u)
    eta, v = float(np.exp(params[0])), params[1:]
    adv = returns - phi @ v
    z = log_u + adv / eta
    zmax = float(np.max(z))
    e = np.exp(z - zmax)
    p = e / np.sum(e)
    lse = zmax + float(np.log(np.sum(e)))
    phi_bar = u @ phi
    g = eta * epsilon + float(phi_bar @ v) + eta * lse
    d_eta = epsilon + lse - float(p @ adv) / eta
    d_v = phi_bar - p @ phi
    return g, np.concatenate([[d_eta * eta], d_v])


def solve_reps_dual_with_values(
    returns: np.ndarray,
    phi: np.ndarray,
    epsilon: float,
    log_u: np.ndarray | None = None,
    init: np.ndarray | None = None,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Minimise :func:`contextual_reps_dual` over ``(log eta, v)`` (L-BFGS-B, analytic gradient, warm-started).

    :param returns: returns ``(n,)``, standardised.
    :param phi: value features ``(n, f)`` (linear context features, or one-hot groups: a free value each).
    :param epsilon: (expected) KL bound.
    :param log_u: log of the normalised base weights (default uniform).
    :param init: previous solution ``[log eta, v]`` (used when its size fits).
    :return: ``eta``, the normalised weights ``p_i ∝ u_i exp((R_i - v' phi_i) / eta)`` and the solution vector.
    """
    n_v = phi.shape[1]
    x0 = init if init is not None and init.shape[0] == n_v + 1 else np.zeros(n_v + 1)
    res = scipy.optimize.minimize(
        contextual_reps_dual,
        x0,
        args=(returns, phi, epsilon, log_u),
        jac=True,
        method="L-BFGS-B",
        bounds=[(np.log(1e-6), np.log(1e6))] + [(None, None)] * n_v,
    )
    eta = float(np.exp(res.x[0]))
    z = (np.zeros(len(returns)) if log_u is None else log_u) + (returns - phi @ res.x[1:]) / eta
    p = np.exp(z - z.max())
    return eta, p / p.sum(), res.x.copy()


def _interpolate(
    old: Gaussian | DiagGaussian, new: Gaussian | DiagGaussian, t_mean: float, t_cov: float
) -> Gaussian | DiagGaussian:
    mean = old.mean + t_mean * (new.mean - old.mean)
    if isinstance(old, DiagGaussian) and isinstance(new, DiagGaussian):
        return DiagGaussian(mean, np.sqrt((1 - t_cov) * old.std**2 + t_cov * new.std**2))
    return Gaussian(mean, cov=(1 - t_cov) * old.cov + t_cov * new.cov)


def project_steps(
    at: Callable[[float, float], Any],
    kl: Callable[[Any], float],
    entropy: Callable[[Any], float],
    epsilon: float | None,
    min_entropy: float | None,
    tol: float = 1e-6,
) -> tuple[Any, float, float]:
    """The decoupled projection of a fitted update onto ``KL(pi || old) <= epsilon`` and ``H(pi) >= min_entropy``.

    ``at(t_mean, t_cov)`` is the distribution with the mean moved by ``t_mean`` and the covariance
    interpolated by ``t_cov`` (``Sigma_t = (1 - t) Sigma + t Sigma'``) towards the fit. The Gaussian KL splits
    into a covariance part and a mean part ``t_mean^2 KL_mu`` (``KL_mu = E[dmu' Sigma_old^-1 dmu] / 2``, the
    KL of ``at(1, 0)``), so the two steps are chosen apart:

    1. ``t_cov``: the largest step (bisection: the covariance KL is convex in ``t``, the entropy of a linear path
       concave) with ``H >= min_entropy`` and covariance KL ``<= epsilon``;
    2. ``t_mean = min(1, sqrt((epsilon - KL_cov(t_cov)) / KL_mu))``: the mean takes the KL budget left.

    A binding entropy bound thus slows the shrinking of the covariance only, not the mean (one common ``t``
    would stall the mean wherever the fit shrinks the covariance faster than the entropy bound allows).

    :param at: the distribution for ``(t_mean, t_cov)``; ``at(0, 0)`` is the old one.
    :param kl: ``KL(. || old)`` (expected over the contexts, for contextual distributions).
    :param entropy: the entropy.
    :param epsilon: KL bound, or None.
    :param min_entropy: lower bound on the entropy, or None.
    :param tol: bisection tolerance on ``t_cov``.
    :return: ``(distribution, t_mean, t_cov)``.
    """
    eps = np.inf if epsilon is None else epsilon
    h_min = -np.inf if min_entropy is None else min_entropy

    def cov_ok(t: float) -> bool:
        g = at(0.0, t)
        return kl(g) <= eps and entropy(g) >= h_min

    t_cov = 1.0 if cov_ok(1.0) else largest_feasible_step(cov_ok, tol)
    budget = eps - kl(at(0.0, t_cov))
    kl_mean = kl(at(1.0, 0.0))
    t_mean = 1.0 if kl_mean <= budget else float(np.sqrt(max(budget, 0.0) / kl_mean) * (1.0 - 1e-9))
    return at(t_mean, t_cov), t_mean, t_cov


def interpolate_to_bounds(
    old: Gaussian | DiagGaussian,
    new: Gaussian | DiagGaussian,
    epsilon: float | None,
    gamma: float | None = None,
    tol: float = 1e-6,
) -> tuple[Gaussian | DiagGaussian, float, float]:
    """Move a fitted Gaussian back towards the old one until ``KL(pi || old) <= epsilon`` and ``H(pi) >= H(old)
    - gamma`` hold exactly (:func:`project_steps`: mean and covariance steps apart).

    :param old: the current distribution.
    :param new: the fitted distribution.
    :param epsilon: KL bound, or None for none.
    :param gamma: bound on the entropy loss, or None for none.
    :param tol: bisection tolerance.
    :return: the distribution taken, its mean step and its covariance step (both in ``[0, 1]``).
    """
    return project_steps(
        lambda tm, tc: _interpolate(old, new, tm, tc),
        lambda g: g.kl(old),
        lambda g: g.entropy(),
        epsilon,
        None if gamma is None else old.entropy() - gamma,
        tol,
    )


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


def moment_kl_step(kl: Callable[[float], float], epsilon: float, t_max: float = 1.0, xtol: float = 1e-12) -> float:
    """The step ``t = 1 / (1 + eta)`` of a moment interpolation ``(1 - t) old + t target`` under ``kl(t) <= epsilon``.

    The dual of ``max sum_i w_i log pi(x_i)  s.t.  KL(pi_old || pi) <= epsilon`` for one moment (mean, shape or
    scale, with the other moments fixed) has the stationary point ``(eta old + target) / (eta + 1)``
    (Abdolmaleki et al. 2017); ``kl`` rises monotonically with ``t``, so the multiplier is the root of ``kl(t) =
    epsilon``, found by bracketed root finding (Brent) on ``[0, t_max]``; ``t_max`` when the bound is inactive.

    :param kl: ``KL(pi_old || pi_t)`` as a function of ``t``, increasing, ``kl(0) = 0`` (may be ``inf``).
    :param epsilon: the bound.
    :param t_max: the largest step (``1``: the weighted-ML target itself; less when ``pi_t`` stops being a
        distribution beyond it).
    :param xtol: tolerance on ``t``; the returned step is on the feasible side.
    :return: ``t`` in ``[0, t_max]`` with ``kl(t) <= epsilon``.
    """
    if not epsilon > 0:
        raise ValueError(f"the KL bound must be positive, got {epsilon}")
    if kl(t_max) <= epsilon:
        return t_max
    t = float(scipy.optimize.brentq(lambda u: min(kl(u), 1e300) - epsilon, 0.0, t_max, xtol=xtol))
    while t > 0.0 and kl(t) > epsilon:  # Brent's root may sit a tolerance on the wrong side
        t = max(0.0, t - xtol)
    return t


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

    :param quad: surrogate ``A`` ``(d, d)``, or its diagonal ``(d,)`` (a diagonal model).
    :param lin: surrogate ``a`` ``(d,)``, or one per context ``(n, d)`` (contextual MORE: ``a + B psi(c)``).
    :param eta: KL multiplier (``eta I - 2 A`` must be positive definite).
    :param omega: entropy multiplier.
    :return: the new mean ``F^-1 f`` (``(d,)`` or ``(n, d)``, as ``lin``) and covariance ``F^-1`` (its diagonal
        ``(d,)`` for a diagonal model).
    """
    d = quad.shape[0]
    if quad.ndim == 1:  # diagonal model: F and its inverse are diagonal
        prec = (eta - 2.0 * quad) / (eta + omega)
        if np.any(prec <= 0):
            raise np.linalg.LinAlgError("eta - 2 A is not positive")
        return (lin / (eta + omega)) / prec, 1.0 / prec
    chol = np.linalg.cholesky((eta * np.eye(d) - 2.0 * quad) / (eta + omega))
    inv_chol = scipy.linalg.solve_triangular(chol, np.eye(d), lower=True)
    cov = inv_chol.T @ inv_chol
    return (lin / (eta + omega)) @ cov, 0.5 * (cov + cov.T)


def more_dual(
    eta: float, omega: float, quad: np.ndarray, lin: np.ndarray, epsilon: float, entropy_bound: float | None
) -> tuple[float, np.ndarray]:
    """The MORE dual ``g(eta, omega)`` and its gradient, in whitened coordinates.

    ``g = eta eps - omega beta + (eta + omega) log Z``, ``Z = ∫ N(z|0,I)^(eta/(eta+omega)) exp(R(z)/(eta+omega))``,
    which for the quadratic surrogate is

    ``g = eta eps - omega beta - eta d log(2 pi) / 2 + (eta + omega) (d log(2 pi) - log|F| + f' F^-1 f) / 2``

    (the constant ``a0`` dropped), with gradient ``(eps - KL(pi* || pi_old), H(pi*) - beta)``. With one linear
    term per context (contextual MORE, Tangkaratt et al. 2017), ``log Z`` and the KL are averaged over the
    contexts: the expected-KL bound.

    :param eta: KL multiplier.
    :param omega: entropy multiplier (0 when there is no entropy bound).
    :param quad: surrogate ``A`` ``(d, d)``, or its diagonal ``(d,)``.
    :param lin: surrogate ``a`` ``(d,)``, or ``(n, d)``: one per context.
    :param epsilon: KL bound.
    :param entropy_bound: lower bound ``beta`` on the new entropy (whitened), or None.
    :return: ``(g, grad)``; ``g = inf`` where ``eta I - 2A`` is not positive definite.
    """
    d = quad.shape[0]
    beta = 0.0 if entropy_bound is None else entropy_bound
    log2pi = float(np.log(2.0 * np.pi))
    if quad.ndim == 1:  # diagonal model: the same terms with a diagonal F
        prec = (eta - 2.0 * quad) / (eta + omega)
        if np.any(prec <= 0):
            return float("inf"), np.array([-1.0, 0.0])
        f = np.atleast_2d(lin) / (eta + omega)
        fv = float(np.mean(np.sum(f**2 / prec, axis=1)))
        log_det_f = float(np.sum(np.log(prec)))
        g = eta * epsilon - omega * beta - 0.5 * eta * d * log2pi + 0.5 * (eta + omega) * (d * log2pi - log_det_f + fv)
        mean_sq = float(np.mean(np.sum((f / prec) ** 2, axis=1)))
        kl = 0.5 * (float(np.sum(1.0 / prec)) + mean_sq - d + log_det_f)
        entropy = 0.5 * (d * (log2pi + 1.0) - log_det_f)
        return g, np.array([epsilon - kl, (entropy - beta) if entropy_bound is not None else 0.0])
    try:
        chol = np.linalg.cholesky((eta * np.eye(d) - 2.0 * quad) / (eta + omega))
    except np.linalg.LinAlgError:
        return float("inf"), np.array([-1.0, 0.0])
    f = np.atleast_2d(lin) / (eta + omega)
    v = scipy.linalg.solve_triangular(chol, f.T, lower=True)  # F^-1/2 f for each context
    fv = float(np.mean(np.sum(v**2, axis=0)))  # mean f' F^-1 f
    log_det_f = 2.0 * float(np.sum(np.log(np.diag(chol))))
    g = eta * epsilon - omega * beta - 0.5 * eta * d * log2pi + 0.5 * (eta + omega) * (d * log2pi - log_det_f + fv)
    # KL(N(m, F^-1) || N(0, I)) = (tr F^-1 + m'm - d + log|F|) / 2, with m = F^-1 f (m'm = |F^-1/2 v|^2)
    inv_chol = scipy.linalg.solve_triangular(chol, np.eye(d), lower=True)
    mean_sq = float(np.mean(np.sum((inv_chol.T @ v) ** 2, axis=0)))
    kl = 0.5 * (float(np.sum(inv_chol**2)) + mean_sq - d + log_det_f)
    entropy = 0.5 * (d * (log2pi + 1.0) - log_det_f)
    return g, np.array([epsilon - kl, (entropy - beta) if entropy_bound is not None else 0.0])


def more_eta_lower_bound(quad: np.ndarray) -> float:
    """Smallest ``eta`` for which ``eta I - 2 A`` is positive definite (plus a relative margin).

    :param quad: surrogate ``A`` ``(d, d)``, or its diagonal ``(d,)``.
    :return: the bound (``>= 1e-10``).
    """
    top = float(np.max(2.0 * quad)) if quad.ndim == 1 else float(np.linalg.eigvalsh(2.0 * quad)[-1])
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

    :param quad: surrogate ``A`` (whitened), or its diagonal (a diagonal model: the solution's ``cov`` is then the
        diagonal of the new covariance).
    :param lin: surrogate ``a`` (whitened).
    :param epsilon: KL bound.
    :param entropy_bound: lower bound on the new (whitened) entropy, or None.
    :param init: previous ``(eta, omega)``.
    :return: the solution.
    """
    eta_min = more_eta_lower_bound(quad)
    eta0, omega0 = init if init is not None else (1.0, 1.0)
    # eta = eta_min + exp(u): the positive-definite region without a hard edge for the line search
    scale = max(eta_min, 1e-3)
    u0 = np.log(max(eta0 - eta_min, 1e-3 * scale))
    x0 = np.array([u0, omega0 if entropy_bound is not None else 0.0])

    def objective(x: np.ndarray) -> tuple[float, np.ndarray]:
        step = float(np.exp(x[0]))
        g, grad = more_dual(eta_min + step, x[1], quad, lin, epsilon, entropy_bound)
        return g, np.array([grad[0] * step, grad[1]])

    res = scipy.optimize.minimize(
        objective,
        x0,
        jac=True,
        method="L-BFGS-B",
        bounds=[(np.log(1e-12 * scale), np.log(1e10)), (0.0, 1e10 if entropy_bound is not None else 0.0)],
        options={"maxiter": 500, "ftol": 1e-15, "gtol": 1e-10},
    )
    res.x = np.array([eta_min + float(np.exp(res.x[0])), res.x[1]])
    eta, omega = float(res.x[0]), float(res.x[1])
    mean, cov = more_closed_form(quad, lin, eta, omega)
    return MoreSolution(eta=eta, omega=omega, mean=mean, cov=cov)


def _decreasing_root(kl: Callable[[float], float], epsilon: float, width: float) -> float | None:
    """The root ``s > 0`` of ``kl(s) = epsilon`` for a ``kl`` that decreases from ``+inf`` (or at least above
    ``epsilon``) at the pole ``s = 0+``, found in ``log s`` by Brent's method from the guess ``width`` (doubled
    until ``kl(width) <= epsilon``, halved by ``e^4`` until ``kl > epsilon``).

    :param kl: the function of the offset ``s`` from the pole (each caller writes its differences as ``gap + s``,
        so that no ``s > 0`` meets the pole in rounding).
    :param epsilon: the bound (finite, > 0).
    :param width: a first guess of the root (> 0).
    :return: the root, or None where ``kl <= epsilon`` even ``1e-200 width`` from the pole (the hard case).
    :raises ValueError: when ``kl`` is not a number, or stays above the bound up to ``s = 1e300``.
    """

    def excess(u: float) -> float:  # log(kl / epsilon) at s = exp(u), clipped to stay finite for Brent
        value = kl(float(np.exp(u)))
        if np.isnan(value):
            raise ValueError("the KL of the trust-region step is not a number: the model has non-finite entries")
        return float(np.clip(np.log(value) - np.log(epsilon) if value > 0 else -1e3, -1e3, 1e3))

    if not (np.isfinite(width) and width > 0):
        raise ValueError("the trust-region step has no finite scale: the model's scale is out of range")
    u_hi = float(np.log(width))
    while excess(u_hi) > 0.0:
        u_hi += float(np.log(2.0))
        if u_hi > 690.0:
            raise ValueError("the trust-region step found no root below 1e300: the model's scale is out of range")
    u_lo = u_hi - 1.0
    while excess(u_lo) <= 0.0:
        if u_lo < u_hi - 460.0 or u_lo < -690.0:
            return None
        u_lo -= 4.0
    return float(np.exp(scipy.optimize.brentq(excess, u_lo, u_hi, xtol=1e-13)))


def _curvature(quad: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Eigenvalues ``e`` of ``2 A`` and eigenvectors (None for a diagonal model: the axes)."""
    if quad.ndim == 1:
        return 2.0 * quad, None
    e, v = np.linalg.eigh(quad + quad.T)
    return e, v


def _check_trust_region(quad: np.ndarray, lin: np.ndarray | None, epsilon: float) -> None:
    if not (np.isfinite(epsilon) and epsilon > 0):
        raise ValueError(f"the KL bound must be a finite number > 0, got {epsilon!r}")
    if not np.all(np.isfinite(quad)) or (lin is not None and not np.all(np.isfinite(lin))):
        raise ValueError("the quadratic model has non-finite coefficients")


def more_mean_step(quad: np.ndarray, lin: np.ndarray, epsilon: float) -> tuple[float, np.ndarray]:
    """CAS-MORE's mean update in whitened coordinates (old distribution ``N(0, I)``; Hüttenrauch & Neumann 2024,
    the mean sub-problem)

    ``max_m E_{N(m, I)}[R]  s.t.  KL(N(m, I) || N(0, I)) = |m|^2 / 2 <= epsilon``

    for ``R(z) = z' A z + a' z + a0``: the stationary point of the Lagrangian is ``m = (lambda I - 2A)^-1 a``
    with ``lambda >= 0`` and ``lambda I - 2A`` positive semi-definite, a trust-region sub-problem solved exactly in
    the eigenbasis ``2A = V diag(e) V'`` (``b = V' a``):

    * ``lambda = 0`` (the model's own optimum, a Newton step) when ``A`` is negative definite and its optimum lies
      inside the bound;
    * else the root of ``|m(lambda)|^2 / 2 = sum_i b_i^2 / (2 (lambda - e_i)^2) = epsilon`` above ``max(e, 0)``
      (decreasing in ``lambda``);
    * the hard case (``b`` orthogonal to the top eigenvectors, ``e_top > 0``, no root): ``lambda = e_top``, the
      other components ``b_i / (e_top - e_i)``, and the rest of the bound spent along a top eigenvector.

    The returned step never leaves the bound.

    :param quad: surrogate ``A`` ``(d, d)``, or its diagonal ``(d,)``.
    :param lin: surrogate ``a`` ``(d,)``.
    :param epsilon: the mean's KL bound (finite, > 0).
    :return: ``(lambda, m)``.
    :raises ValueError: for a bound that is not a finite positive number, or a model with non-finite entries.
    """
    _check_trust_region(quad, lin, epsilon)
    e, v = _curvature(quad)
    b = lin if v is None else v.T @ lin
    top = float(np.max(e))
    lo = max(top, 0.0)
    gap = lo - e  # lambda - e = gap + s for lambda = lo + s: never zero for s > 0

    def kl(s: float) -> float:
        return 0.5 * float(np.sum((b / (gap + s)) ** 2))

    if top < 0.0 and kl(0.0) <= epsilon:
        s: float | None = 0.0
    else:
        largest = float(np.max(np.abs(b)))  # |b| without overflowing its squares
        norm_b = largest * float(np.linalg.norm(b / largest)) if largest > 0 else 0.0
        s = _decreasing_root(kl, epsilon, max(norm_b, 1e-300) / np.sqrt(2 * epsilon))
    if s is None:  # the hard case: lambda = e_top
        s = 0.0
        coef = np.divide(b, gap, out=np.zeros_like(b), where=gap > 0)
        if top > 0.0:
            coef[int(np.argmax(e))] += np.sqrt(max(2.0 * epsilon - float(coef @ coef), 0.0))
    else:
        coef = b / (gap + s)
    taken = 0.5 * float(coef @ coef)
    if taken > epsilon:  # a root a rounding error outside
        coef *= np.sqrt(epsilon / taken)
    return lo + s, coef if v is None else v @ coef


def more_cov_step(quad: np.ndarray, epsilon: float) -> tuple[float, np.ndarray]:
    """CAS-MORE's covariance update in whitened coordinates (old distribution ``N(0, I)``; Hüttenrauch & Neumann
    2024, the covariance sub-problem)

    ``max_S E_{N(0, S)}[R] = tr(A S) + const  s.t.  KL(N(0, S) || N(0, I)) = (tr S - d - log|S|) / 2 <= epsilon``:

    the Lagrangian's stationary point is ``S^-1 = I - 2A / nu``, so in the eigenbasis of ``2A = V diag(e) V'``
    ``S = V diag(s) V'`` with ``s_i = nu / (nu - e_i)``, ``nu > max(e, 0)``. The KL falls from infinity (at the
    pole) to 0 as ``nu`` grows, so the bound binds whenever ``A != 0``, and ``nu`` is its exact root. No entropy
    bound: CAS-MORE sets the step size apart (:class:`~sb3_policysearch.search.more.MOREOptimizer`, ``variant=
    "cas"``).

    :param quad: surrogate ``A`` ``(d, d)``, or its diagonal ``(d,)``.
    :param epsilon: the covariance's KL bound (finite, > 0).
    :return: ``(nu, S)``; ``S`` is the diagonal ``(d,)`` for a diagonal model; ``nu = inf`` (``S = I``) for
        ``A = 0``.
    :raises ValueError: for a bound that is not a finite positive number, or a model with non-finite entries.
    """
    _check_trust_region(quad, None, epsilon)
    e, v = _curvature(quad)
    if not np.any(e):
        return float("inf"), np.ones(len(e)) if v is None else np.eye(len(e))

    lo = max(float(np.max(e)), 0.0)
    gap = lo - e  # nu - e = gap + t for nu = lo + t

    def kl(t: float) -> float:
        # s - 1 - log s with s = nu / (nu - e): e / (nu - e) - log(nu / (nu - e)), each term >= 0
        ratio = e / (gap + t)
        return 0.5 * float(np.sum(ratio - np.log1p(ratio)))

    root = _decreasing_root(kl, epsilon, float(np.max(np.abs(e))) / np.sqrt(epsilon))
    if root is None:  # (the KL is infinite at the pole whenever A != 0)
        raise ValueError("the covariance step found no root: the model's scale is out of range")
    t = root
    for _ in range(64):  # on the feasible side of a root found to a tolerance
        if kl(t) <= epsilon:
            break
        t *= 1.0 + 1e-9
    nu = lo + t
    s = 1.0 + e / (gap + t)
    return nu, s if v is None else (v * s) @ v.T
