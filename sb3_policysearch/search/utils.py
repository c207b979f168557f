"""Return transforms and input checks shared by the optimizers. Returns are always *maximised*."""

from __future__ import annotations

from typing import Literal

import numpy as np

__all__ = ["ReturnTransform", "centered_ranks", "check_returns", "check_thetas", "transform_returns"]

ReturnTransform = Literal["none", "normalize", "rank"]


def check_thetas(thetas: np.ndarray, dim: int) -> np.ndarray:
    """Validate a population of search vectors.

    :param thetas: population ``(n, dim)``.
    :param dim: expected dimension.
    :return: the population as a float64 array.
    :raises ValueError: on a wrong shape or non-finite entries.
    """
    arr = np.asarray(thetas, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise ValueError(
            f"search vectors must have shape (n, {dim}), got {arr.shape}: pass the array returned by ask()"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("search vectors contain NaN or inf")
    return arr


def check_returns(returns: np.ndarray, n: int) -> np.ndarray:
    """Validate returns: one finite value per candidate.

    :param returns: returns ``(n,)``.
    :param n: number of candidates.
    :return: a float64 copy (the caller's array is never modified).
    :raises ValueError: on a wrong length or NaN / infinite returns, naming the offending candidates.
    """
    arr = np.array(returns, dtype=np.float64, copy=True).reshape(-1)
    if arr.shape[0] != n:
        raise ValueError(f"got {arr.shape[0]} returns for {n} candidates: give one return per search vector")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise ValueError(
            f"returns of candidates {bad[:10].tolist()} are NaN or infinite ({arr[bad[:3]].tolist()}): "
            "the environment produced non-finite rewards; fix the reward or clip it (e.g. with a "
            "gymnasium TransformReward wrapper) before searching"
        )
    return arr


def centered_ranks(returns: np.ndarray) -> np.ndarray:
    """Centered rank utilities in ``[-0.5, 0.5]`` (ties get their average rank).

    :param returns: returns ``(n,)``.
    :return: utilities ``(n,)``, the best return mapped to 0.5.
    """
    n = returns.shape[0]
    if n == 1:
        return np.zeros(1)
    order = np.argsort(returns, kind="stable")
    ranks = np.empty(n)
    ranks[order] = np.arange(n, dtype=np.float64)
    # average ranks over ties so that equal returns get equal utility
    uniq, inverse = np.unique(returns, return_inverse=True)
    if uniq.shape[0] < n:
        sums = np.bincount(inverse, weights=ranks)
        counts = np.bincount(inverse)
        ranks = (sums / counts)[inverse]
    return ranks / (n - 1) - 0.5


def transform_returns(returns: np.ndarray, how: ReturnTransform) -> np.ndarray:
    """Make returns scale-free.

    :param returns: returns ``(n,)``.
    :param how: ``"none"``; ``"normalize"``: ``(R - mean) / std`` (zeros when all returns are equal);
        ``"rank"``: :func:`centered_ranks`.
    :return: transformed returns ``(n,)``.
    """
    if how == "none":
        return returns.copy()
    if how == "rank":
        return centered_ranks(returns)
    if how == "normalize":
        std = float(np.std(returns))
        centered = returns - np.mean(returns)
        return centered / std if std > 1e-12 * max(1.0, float(np.max(np.abs(returns)))) else 0.0 * centered
    raise ValueError(f"unknown return transform {how!r}: use 'none', 'normalize' or 'rank'")
