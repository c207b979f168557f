"""Quadratic surrogate models of the return, fitted by ridge regression on whitened samples (MORE), and the return
transformation they are fitted on."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = [
    "FULL_MODEL_MAX_DIM",
    "OUTLIER_SCALES",
    "ContextualQuadraticModel",
    "QuadraticModel",
    "ReturnScaling",
    "fit_contextual_quadratic",
    "fit_quadratic",
    "model_features",
    "quadratic_features",
    "r2_score",
    "resolve_model",
    "standardize_returns",
]

#: above this dimension MORE fits a diagonal quadratic model by default: a full one has ``1 + d + d (d + 1) / 2``
#: coefficients (1,326 at d = 50), needs a sample pool of about 1.5 times that and an SVD of the pool per generation
FULL_MODEL_MAX_DIM = 40

#: returns further than this many robust standard deviations from the median are winsorised before the fit (100:
#: the returns of a quadratic in MORE's pool never reach it on the black-box benchmark, while 10 or 30 clip the
#: older generations' returns and cost 26% or 3% more evaluations on the 10-d ellipsoid; returns spanning orders of
#: magnitude are clipped all the same)
OUTLIER_SCALES = 100.0


def model_features(dim: int, model: str) -> int:
    """Number of coefficients of a quadratic model in ``dim`` dimensions.

    :param dim: dimension.
    :param model: ``"full"`` (``1 + d + d (d + 1) / 2``), ``"diagonal"`` (``1 + 2 d``) or ``"linear"``
        (``1 + d``).
    :return: the count.
    """
    return 1 + dim + {"full": dim * (dim + 1) // 2, "diagonal": dim, "linear": 0}[model]


def resolve_model(dim: int, requested: str | None, diagonal: bool, owner: str) -> str:
    """The form of MORE's quadratic model: ``requested`` when given, else ``"full"`` up to
    :data:`FULL_MODEL_MAX_DIM` dimensions and ``"diagonal"`` above (with a one-line notice).

    :param dim: search dimension.
    :param requested: ``"full"``, ``"diagonal"`` or None.
    :param diagonal: whether the search distribution is diagonal (a full model then cannot be used).
    :param owner: the optimizer's name, for messages.
    :return: ``"full"`` or ``"diagonal"``.
    :raises ValueError: on an unknown form, or a full model with a diagonal distribution.
    """
    if requested not in (None, "full", "diagonal"):
        raise ValueError(f"{owner}: model must be 'full', 'diagonal' or None (by dimension), got {requested!r}")
    if requested == "full" and diagonal:
        raise ValueError(
            f"{owner}: a full quadratic model needs a full covariance (its update couples all coordinates): pass "
            "diagonal=False, or model='diagonal'"
        )
    if requested is not None:
        return requested
    if diagonal:
        return "diagonal"
    if dim <= FULL_MODEL_MAX_DIM:
        return "full"
    warnings.warn(
        f"{owner}: {dim} dimensions > {FULL_MODEL_MAX_DIM}: fitting a diagonal quadratic model "
        f"({model_features(dim, 'diagonal')} coefficients instead of {model_features(dim, 'full')}); pass "
        "model='full' to force the full one",
        stacklevel=3,
    )
    return "diagonal"


@dataclass
class ReturnScaling:
    """The return transformation of :func:`standardize_returns`, kept to score later returns the same way:
    ``y = (clip((R - c) / norm, -half_width, half_width) - offset) / scale``.

    :param center: the median ``c`` of the returns (None: each group's own median).
    :param norm: the largest deviation from the median, a pre-scaling that keeps squares finite.
    :param half_width: the winsorisation bound, in units of ``norm``.
    :param offset: mean of the winsorised returns.
    :param scale: their standard deviation.
    """

    center: float | None
    norm: float
    half_width: float
    offset: float
    scale: float

    def __call__(self, returns: np.ndarray) -> np.ndarray:
        """Transform returns of one new group (generation) with the statistics of the fit.

        :param returns: returns ``(n,)``.
        :return: targets ``(n,)``.
        """
        r = np.asarray(returns, dtype=np.float64)
        center = float(np.median(r)) if self.center is None else self.center
        u = np.clip((r - center) / self.norm, -self.half_width, self.half_width)
        return (u - self.offset) / self.scale


def standardize_returns(
    returns: np.ndarray, groups: np.ndarray | None = None
) -> tuple[np.ndarray, ReturnScaling] | None:
    """MORE's return transformation: a winsorised standardisation, invariant to the scale and shift of the returns.

    ``u = (R - median) / max|R - median|`` (per group when ``groups`` are given: each group's intercept is free, so
    only deviations within a group matter), winsorised at ``OUTLIER_SCALES`` robust standard deviations
    (``1.4826 MAD``, or ``1.2533`` times the mean absolute deviation where more than half the returns tie), then
    standardised, ``y = (u - mean u) / std u``.

    Why this one: the model is fitted by least squares, so one return a hundred orders of magnitude above the others
    would make it a spike around that sample and the update a random jump (or, past ``1e154``, an overflow);
    winsorising bounds the influence of any one return, and median/MAD are affine-equivariant, so ``a R + b``
    (``a > 0``) gives the same targets. Where no return is an outlier (a quadratic's returns under a Gaussian) the
    targets are exactly the plain z-scores ``(R - mean R) / std R`` of the original MORE, so the fit, and MORE's
    speed on quadratics, are unchanged. Ranks would be invariant too, but a quadratic model cannot fit the ranks of
    a quadratic exactly, which slows MORE on the problems it is best at.

    :param returns: returns ``(n,)``; not modified.
    :param groups: optional group index per sample (e.g. the generation, under common random numbers).
    :return: the targets ``(n,)`` and the transformation, or None when the returns are all equal (nothing to fit).
    """
    r = np.asarray(returns, dtype=np.float64)
    center: float | None = None
    if groups is None:
        center = float(np.median(r))
        dev = r - center
    else:
        index = np.unique(np.asarray(groups), return_inverse=True)[1].reshape(-1)
        medians = np.array([np.median(r[index == g]) for g in range(int(index.max()) + 1)])
        dev = r - medians[index]
    norm = float(np.max(np.abs(dev)))
    if not norm > 0 or not np.isfinite(norm):
        return None
    u = dev / norm
    robust_std = 1.4826 * float(np.median(np.abs(u)))
    if robust_std <= 0:  # more than half of the returns tie: the mean absolute deviation is still positive
        robust_std = 1.2533 * float(np.mean(np.abs(u)))
    half_width = OUTLIER_SCALES * robust_std
    u = np.clip(u, -half_width, half_width)
    offset, scale = float(np.mean(u)), float(np.std(u))
    if not scale > 1e-12 * half_width:
        return None
    return (u - offset) / scale, ReturnScaling(center, norm, half_width, offset, scale)


def quadratic_features(z: np.ndarray) -> np.ndarray:
    """Features ``[1, z, z_i z_j (i <= j)]`` of each row of ``z``.

    :param z: points ``(n, d)``.
    :return: features ``(n, 1 + d + d (d + 1) / 2)``.
    """
    n, d = z.shape
    iu = np.triu_indices(d)
    quad = (z[:, :, None] * z[:, None, :])[:, iu[0], iu[1]]
    return np.concatenate([np.ones((n, 1)), z, quad], axis=1)


@dataclass
class QuadraticModel:
    """``R(z) ~ z' A z + a' z + a0`` with symmetric ``A``.

    :param quad: ``A`` ``(d, d)``, or its diagonal ``(d,)`` (a diagonal model).
    :param lin: ``a`` ``(d,)``.
    :param const: ``a0``.
    """

    quad: np.ndarray
    lin: np.ndarray
    const: float

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Evaluate at each row of ``z``.

        :param z: points ``(n, d)``.
        :return: values ``(n,)``.
        """
        quad = (z**2) @ self.quad if self.quad.ndim == 1 else np.einsum("ni,ij,nj->n", z, self.quad, z)
        return quad + z @ self.lin + self.const

    def expectation(self, mean: np.ndarray, cov: np.ndarray) -> float:
        """``E[R(z)]`` under ``N(mean, cov)``: ``tr(A cov) + mean' A mean + a' mean + a0``.

        :param mean: mean ``(d,)``.
        :param cov: covariance ``(d, d)``.
        :return: the expectation.
        """
        quad = np.diag(self.quad) if self.quad.ndim == 1 else self.quad
        return float(np.sum(quad * cov) + mean @ quad @ mean + self.lin @ mean + self.const)


def _group_sums(x: np.ndarray, index: np.ndarray, n_groups: int) -> np.ndarray:
    """The column sums of ``x`` per group, each accumulated row by row from zero (the order of ``np.bincount``):
    one vectorised row addition per sample when there are fewer samples than columns (a diagonal model in many
    dimensions), else one ``bincount`` per column.

    :param x: samples ``(n, D)``.
    :param index: group of each sample ``(n,)`` in ``[0, n_groups)``.
    :param n_groups: number of groups.
    :return: sums ``(n_groups, D)``.
    """
    if x.shape[0] >= x.shape[1]:
        return np.stack([np.bincount(index, weights=col, minlength=n_groups) for col in x.T], axis=1)
    sums = np.zeros((n_groups, x.shape[1]))
    for row, group in zip(x, index, strict=True):
        sums[group] += row
    return sums


def _ridge_fit(
    x: np.ndarray, y: np.ndarray, ridge: float | None, groups: np.ndarray | None, weights: np.ndarray | None = None
) -> tuple[np.ndarray, float]:
    """Ridge regression of ``y`` on the columns of ``x`` plus unpenalised intercepts (one, or one per group).

    The intercepts are projected out first (Frisch-Waugh: features and targets centred, per group), then the
    ridge solution is read off one SVD of the centred features. With ``ridge=None`` the penalty is chosen from a
    log grid by leave-one-out cross-validation (the PRESS statistic, exact for ridge regression through the hat
    matrix): a pool that is small or noisy against the features gets a smooth model instead of an interpolating
    one. With sample ``weights`` (importance weights) it minimises ``sum_i w_i (y_i - x_i' b - c)^2 + lam |b|^2``
    (weighted centring, rows scaled by ``sqrt(w_i)``; the weights are rescaled to mean 1, so ``ridge`` keeps its
    meaning).

    :return: the coefficients and the mean intercept.
    """
    n = x.shape[0]
    index = np.zeros(n, dtype=np.int64) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    index = index.reshape(-1)
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64) / np.mean(weights)
    counts = np.bincount(index, weights=w).astype(np.float64)
    x_mean = _group_sums(x * w[:, None], index, counts.size) / counts[:, None]
    y_mean = np.bincount(index, weights=y * w) / counts
    root = np.sqrt(w)
    xc, yc = (x - x_mean[index]) * root[:, None], (y - y_mean[index]) * root
    u, sv, vt = np.linalg.svd(xc, full_matrices=False)
    uty = u.T @ yc

    def press(lam: float) -> float:
        shrink = sv**2 / (sv**2 + lam)
        h = w / counts[index] + (u**2) @ shrink  # hat-matrix diagonal, the intercepts' share included
        return float(np.mean(((yc - u @ (shrink * uty)) / np.maximum(1.0 - h, 1e-9)) ** 2))

    if ridge is None:
        grid = n * np.logspace(-8, 2, 21)
        lam = float(grid[int(np.argmin([press(g) for g in grid]))])
    else:
        lam = max(ridge * n, 1e-300)
    w = vt.T @ (uty * sv / (sv**2 + lam))
    return w, float(np.mean(y_mean - x_mean @ w))


def _unpack_quad(w: np.ndarray, d: int) -> np.ndarray:
    quad = np.zeros((d, d))
    quad[np.triu_indices(d)] = w
    return 0.5 * (quad + quad.T)  # off-diagonal features z_i z_j carry 2 A_ij: halving both triangles gives A


def fit_quadratic(
    z: np.ndarray,
    y: np.ndarray,
    ridge: float | None = 1e-6,
    groups: np.ndarray | None = None,
    diagonal: bool = False,
    linear: bool = False,
) -> QuadraticModel:
    """Ridge regression of ``y`` on :func:`quadratic_features` (the intercepts are not penalised), or on ``[z,
    z^2]`` for a diagonal model.

    :param z: whitened samples ``(n, d)``.
    :param y: targets ``(n,)`` (standardised returns).
    :param ridge: penalty on the linear and quadratic coefficients, relative to ``n``; None: chosen by
        leave-one-out cross-validation.
    :param groups: optional group index per sample (e.g. the generation): one free intercept per group instead of
        one shared, for returns that are comparable within a group only (common random numbers: every
        generation plays its own episode seeds). The model's ``const`` is then the mean intercept.
    :param diagonal: fit ``A`` diagonal (``1 + 2 d`` coefficients); ``quad`` is then the vector of its diagonal.
    :param linear: fit ``A = 0`` (``1 + d`` coefficients; ``quad`` is a zero diagonal): the first model of a pool
        too small for a quadratic one.
    :return: the fitted model.
    """
    d = z.shape[1]
    if linear:
        w, const = _ridge_fit(z, y, ridge, groups)
        return QuadraticModel(quad=np.zeros(d), lin=w, const=const)
    if diagonal:
        w, const = _ridge_fit(np.concatenate([z, z**2], axis=1), y, ridge, groups)
        return QuadraticModel(quad=w[d:].copy(), lin=w[:d].copy(), const=const)
    w, const = _ridge_fit(quadratic_features(z)[:, 1:], y, ridge, groups)
    return QuadraticModel(quad=_unpack_quad(w[d:], d), lin=w[:d], const=const)


@dataclass
class ContextualQuadraticModel:
    """``R(z, psi) ~ z' A z + z' (a + B psi) + b' psi + psi' C psi + a0`` (contextual MORE's surrogate).

    :param quad: ``A`` ``(d, d)``, or its diagonal ``(d,)``.
    :param lin: ``a`` ``(d,)``.
    :param cross: ``B`` ``(d, k)``.
    :param context_lin: ``b`` ``(k,)``.
    :param context_quad: ``C`` ``(k, k)``.
    :param const: ``a0``.
    """

    quad: np.ndarray
    lin: np.ndarray
    cross: np.ndarray
    context_lin: np.ndarray
    context_quad: np.ndarray
    const: float

    def __call__(self, z: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """Evaluate at each pair of rows.

        :param z: points ``(n, d)``.
        :param psi: context features ``(n, k)``.
        :return: values ``(n,)``.
        """
        quad = (z**2) @ self.quad if self.quad.ndim == 1 else np.einsum("ni,ij,nj->n", z, self.quad, z)
        return (
            quad
            + np.einsum("ni,ij,nj->n", z, self.cross, psi)
            + z @ self.lin
            + psi @ self.context_lin
            + np.einsum("ni,ij,nj->n", psi, self.context_quad, psi)
            + self.const
        )


def fit_contextual_quadratic(
    z: np.ndarray,
    psi: np.ndarray,
    y: np.ndarray,
    ridge: float | None = 1e-6,
    groups: np.ndarray | None = None,
    diagonal: bool = False,
    weights: np.ndarray | None = None,
) -> ContextualQuadraticModel:
    """Ridge regression of ``y`` on ``[z, z_i z_j, z_i psi_l, psi, psi_l psi_m]`` plus intercepts (as
    :func:`fit_quadratic`).

    :param z: whitened samples ``(n, d)``.
    :param psi: standardised context features ``(n, k)``.
    :param y: targets ``(n,)``.
    :param ridge: penalty relative to ``n``; None: chosen by leave-one-out cross-validation.
    :param groups: optional group index per sample (one intercept per group).
    :param diagonal: fit ``A`` diagonal (``z_i^2`` features only); ``quad`` is then its diagonal.
    :param weights: positive sample weights ``(n,)`` (weighted least squares), or None.
    :return: the fitted model.
    """
    d, k = z.shape[1], psi.shape[1]
    n_quad, n_ctx_quad = (d if diagonal else d * (d + 1) // 2), k * (k + 1) // 2
    cross = (z[:, :, None] * psi[:, None, :]).reshape(z.shape[0], d * k)
    z_terms = np.concatenate([z, z**2], axis=1) if diagonal else quadratic_features(z)[:, 1:]
    x = np.concatenate([z_terms, cross, quadratic_features(psi)[:, 1:]], axis=1)
    w, const = _ridge_fit(x, y, ridge, groups, weights)
    i = d + n_quad
    return ContextualQuadraticModel(
        quad=w[d:i].copy() if diagonal else _unpack_quad(w[d:i], d),
        lin=w[:d],
        cross=w[i : i + d * k].reshape(d, k),
        context_lin=w[i + d * k : i + d * k + k],
        context_quad=_unpack_quad(w[i + d * k + k : i + d * k + k + n_ctx_quad], k),
        const=const,
    )


def r2_score(pred: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None) -> float:
    """Coefficient of determination of predictions; with ``groups``, of the variation within each group only
    (each group, e.g. generation, has its own intercept).

    :param pred: predictions ``(n,)``.
    :param y: targets ``(n,)``.
    :param groups: optional group index per sample.
    :return: ``1 - mean((y - pred)^2) / var(y)`` (after centring within groups).
    """
    pred, y = np.array(pred, dtype=np.float64), np.array(y, dtype=np.float64)
    if groups is not None:
        index = np.unique(groups, return_inverse=True)[1].reshape(-1)
        counts = np.bincount(index)
        pred -= (np.bincount(index, weights=pred) / counts)[index]
        y -= (np.bincount(index, weights=y) / counts)[index]
    return float(1.0 - np.mean((y - pred) ** 2) / max(float(np.var(y)), 1e-300))
