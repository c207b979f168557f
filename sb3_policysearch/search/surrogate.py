"""Quadratic surrogate models of the return, fitted by ridge regression on whitened samples (MORE)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["QuadraticModel", "fit_quadratic", "quadratic_features"]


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

    :param quad: ``A`` ``(d, d)``.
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
        return np.einsum("ni,ij,nj->n", z, self.quad, z) + z @ self.lin + self.const

    def expectation(self, mean: np.ndarray, cov: np.ndarray) -> float:
        """``E[R(z)]`` under ``N(mean, cov)``: ``tr(A cov) + mean' A mean + a' mean + a0``.

        :param mean: mean ``(d,)``.
        :param cov: covariance ``(d, d)``.
        :return: the expectation.
        """
        return float(np.sum(self.quad * cov) + mean @ self.quad @ mean + self.lin @ mean + self.const)


def fit_quadratic(z: np.ndarray, y: np.ndarray, ridge: float = 1e-6) -> QuadraticModel:
    """Ridge regression of ``y`` on :func:`quadratic_features` (the intercept is not penalised).

    :param z: whitened samples ``(n, d)``.
    :param y: targets ``(n,)`` (standardised returns).
    :param ridge: penalty on the linear and quadratic coefficients, relative to ``n``.
    :return: the fitted model.
    """
    n, d = z.shape
    phi = quadratic_features(z)
    penalty = np.full(phi.shape[1], ridge * n)
    penalty[0] = 0.0
    w = np.linalg.solve(phi.T @ phi + np.diag(penalty), phi.T @ y)
    quad = np.zeros((d, d))
    iu = np.triu_indices(d)
    quad[iu] = w[1 + d :]
    quad = 0.5 * (quad + quad.T)  # off-diagonal features z_i z_j carry 2 A_ij: halving both triangles gives A
    return QuadraticModel(quad=quad, lin=w[1 : 1 + d], const=float(w[0]))
