"""Return transforms and input checks shared by the optimizers. Returns are always *maximised*."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

__all__ = [
    "ReturnTransform",
    "centered_ranks",
    "check_returns",
    "check_thetas",
    "copy_history",
    "exponential_weights",
    "load_history",
    "mixture_log_weights",
    "returns_are_flat",
    "tie_average",
    "transform_returns",
]

#: returns whose range is below this fraction of their largest magnitude are "all equal" (a flat generation)
FLAT_RTOL = 1e-12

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


def returns_are_flat(returns: np.ndarray, axis: int | None = None) -> bool:
    """Whether a generation's returns are all equal, ``max R - min R <= FLAT_RTOL * max |R|``: they rank no candidate
    above another, so the generation carries no information about where to search (scale-free: ``a R + b`` with
    ``|b|`` not dwarfing the spread gives the same answer).

    :param returns: returns ``(n,)``, or ``(n, T)`` with ``axis=0``: flat only if every column is.
    :param axis: None for a vector; 0 to test each column of a matrix.
    :return: True when flat.
    """
    r = np.asarray(returns, dtype=np.float64)
    spread = np.max(r, axis=axis) - np.min(r, axis=axis)
    return bool(np.all(spread <= FLAT_RTOL * np.max(np.abs(r), axis=axis)))


def tie_average(sorted_returns: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Rank weights with ties shared: candidates of equal return get the mean of the weights of the ranks they
    span (their sum is unchanged), so an order among equal returns (the sampling order) carries no weight.

    :param sorted_returns: returns sorted best first ``(lambda,)``.
    :param weights: weight of each rank, best first ``(lambda,)``.
    :return: the weight of each sorted candidate; ``weights`` itself when no two returns are equal.
    """
    starts = np.flatnonzero(np.r_[True, sorted_returns[1:] != sorted_returns[:-1]])
    if starts.size == sorted_returns.shape[0]:
        return weights
    counts = np.diff(np.r_[starts, sorted_returns.shape[0]])
    return np.repeat(np.add.reduceat(np.asarray(weights, dtype=np.float64), starts) / counts, counts)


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


def exponential_weights(returns: np.ndarray, beta: float) -> np.ndarray:
    """``w_i ∝ exp(beta (R_i - max R) / (max R - min R))``: the exponential transformation of returns scaled to
    ``[0, 1]`` (RWR's success probabilities; PI2's ``exp(-h (S - min S) / (max S - min S))`` with cost ``S =
    -R``).

    :param returns: returns ``(n,)``, or ``(n, T)`` for one weighting per column (PI2's time steps).
    :param beta: temperature (``h`` in PI2).
    :return: weights of the shape of ``returns``, summing to one over the candidates (uniform where all returns
        are equal).
    """
    r = np.asarray(returns, dtype=np.float64)
    best = np.max(r, axis=0)
    spread = best - np.min(r, axis=0)
    w = np.exp(beta * (r - best) / np.where(spread > 0, spread, 1.0))  # all ones where the spread is zero
    return w / np.sum(w, axis=0)


def mixture_log_weights(log_p: np.ndarray, log_q: np.ndarray) -> np.ndarray:
    """Normalised log importance weights of samples drawn from an equal mixture of distributions (multiple
    importance sampling, balance heuristic): ``u_i ∝ p(x_i) / (mean_j q_j(x_i))``.

    :param log_p: log-density of the target at each sample ``(n,)``.
    :param log_q: log-densities of the mixture components at each sample ``(m, n)``.
    :return: ``log u`` ``(n,)``, normalised (``logsumexp = 0``).
    """
    log_u = log_p - (np.logaddexp.reduce(log_q, axis=0) - np.log(log_q.shape[0]))
    return log_u - np.logaddexp.reduce(log_u)


def copy_history(history: Sequence[tuple[np.ndarray, ...]]) -> list[tuple[np.ndarray, ...]]:
    """The reused samples of earlier generations (REPS and contextual REPS keep ``(thetas, returns, ...)`` per
    generation) as copies, for a ``state_dict``.

    :param history: one tuple of arrays per generation.
    :return: the same, copied.
    """
    return [tuple(a.copy() for a in h) for h in history]


def load_history(state: dict[str, Any]) -> list[tuple[np.ndarray, ...]]:
    """The reused samples from a state written by :func:`copy_history` (none when the state has no history).

    :param state: the optimizer's state.
    :return: one tuple of arrays per generation.
    """
    return [tuple(np.asarray(a) for a in h) for h in state.get("history", [])]
