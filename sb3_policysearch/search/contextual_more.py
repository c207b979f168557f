"""Contextual MORE (Tangkaratt, van Hoof, Parisi, Neumann, Peters & Sugiyama 2017) over ``pi(theta | c) =
N(theta | M phi(c), Sigma)``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import scipy.linalg

from sb3_policysearch.search.contextual import (
    ContextualSearchOptimizer,
    interpolate_contextual,
    repeated_context_groups,
    too_few_contexts,
)
from sb3_policysearch.search.duals import solve_more_dual
from sb3_policysearch.search.gaussian import ContextualGaussian, default_context_features
from sb3_policysearch.search.linalg import cholesky
from sb3_policysearch.search.more import ENTROPY_SCHEDULE_ATTRIBUTES, EntropyLossSchedule
from sb3_policysearch.search.surrogate import (
    ReturnScaling,
    fit_contextual_quadratic,
    model_features,
    r2_score,
    resolve_model,
    standardize_returns,
)

__all__ = ["ContextualMOREOptimizer"]


class ContextualMOREOptimizer(EntropyLossSchedule, ContextualSearchOptimizer):
    """Contextual MORE (Tangkaratt, van Hoof, Parisi, Neumann, Peters & Sugiyama 2017; the contextual form of
    Abdolmaleki et al. 2015): a quadratic model of the return in ``theta`` and the context, and the exact
    expected-KL / entropy update it allows.

    Each generation:

    1. whiten the pool by the current distribution, ``z = L^-1 (theta - M phi(c))``, standardise the context
       features ``psi = (phi_1:(c) - m) / s``, make the returns scale- and shift-free as MORE does
       (:func:`~sb3_policysearch.search.surrogate.standardize_returns`), and fit
       ``R ~ z' A z + z' (a + B psi) + h(psi)`` by ridge regression
       (:func:`~sb3_policysearch.search.surrogate.fit_contextual_quadratic`; ``h`` quadratic in ``psi``, plus
       one intercept per generation under ``generation_offsets``, or one per context when contexts repeat);
    2. minimise the dual ``g(eta, omega) = mean_c g_MORE(eta, omega; A, a + B psi(c))`` (the context value
       baseline is ``h``, which drops out; :func:`~sb3_policysearch.search.duals.solve_more_dual` with one linear
       term per context). The new policy is ``Sigma' = L F^-1 L'`` with ``F = (eta I - 2A) / (eta + omega)``
       and ``mu'(c) = M phi(c) + L F^-1 (a + B psi(c)) / (eta + omega)``, which is again linear in ``phi(c)``;
    3. the entropy-loss bound follows MORE's rule (:class:`~sb3_policysearch.search.more.EntropyLossSchedule`)
       from the last model's out-of-sample ``R^2``.

    :param dim: dimension of ``theta``.
    :param context_dim: dimension of ``c``.
    :param mean: initial ``theta``.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation.
    :param features: feature map ``phi`` (``[1, c]`` by default).
    :param epsilon: expected-KL bound.
    :param entropy_loss: initial entropy-loss bound ``gamma_0``.
    :param min_entropy_loss: smallest ``gamma`` (default ``entropy_loss``).
    :param max_entropy_loss: largest ``gamma`` (None: unbounded).
    :param adapt_entropy: use the ``R^2`` rule; False keeps ``gamma`` fixed.
    :param pool_size: samples the model is fitted to (default 1.5 times its features, at least twice the
        population).
    :param ridge: ridge penalty of the model fit relative to the pool size (None: chosen by leave-one-out
        cross-validation).
    :param generation_offsets: one model intercept per generation (returns comparable within a generation only).
    :param model: ``"full"`` or ``"diagonal"`` ``A`` (None: full up to
        :data:`~sb3_policysearch.search.surrogate.FULL_MODEL_MAX_DIM` dimensions, diagonal above, with a notice).
    """

    name = "contextual_more"
    state_attributes: ClassVar[tuple[str, ...]] = (
        *ENTROPY_SCHEDULE_ATTRIBUTES,
        "pool_size",
        "ridge",
        "generation_offsets",
        "eta",
        "omega",
        "model",
    )

    def __init__(
        self,
        dim: int,
        context_dim: int,
        *,
        mean: np.ndarray | None = None,
        sigma: float = 1.0,
        seed: int | None = None,
        population_size: int | None = None,
        features: Callable[[np.ndarray], np.ndarray] = default_context_features,
        epsilon: float = 0.5,
        entropy_loss: float = 0.1,
        min_entropy_loss: float | None = None,
        max_entropy_loss: float | None = None,
        adapt_entropy: bool = True,
        pool_size: int | None = None,
        ridge: float | None = 1e-6,
        generation_offsets: bool = False,
        model: str | None = None,
    ):
        super().__init__(
            dim, context_dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, features=features
        )
        self.model = resolve_model(self.dim, model, False, "contextual MORE")
        self._init_entropy_schedule(epsilon, entropy_loss, min_entropy_loss, max_entropy_loss, adapt_entropy)
        k = self.dist.gain.shape[1] - 1
        n_features = model_features(dim, self.model) + dim * k + k + k * (k + 1) // 2
        self.pool_size = int(pool_size or max(int(1.5 * n_features), 2 * self.population_size))
        self.ridge = None if ridge is None else float(ridge)
        self.generation_offsets = bool(generation_offsets)
        self.eta, self.omega = 1.0, 1.0
        self._pool: list[np.ndarray] = [np.zeros((0, dim)), np.zeros((0, context_dim)), np.zeros(0), np.zeros(0)]
        # the last model with the coordinates it was fitted in, to score the next generation out of sample
        self._predictor: tuple[Any, ...] | None = None

    def _psi(self, phi: np.ndarray, m: np.ndarray, s: np.ndarray) -> np.ndarray:
        return (phi[:, 1:] - m) / s

    def _adapt(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray) -> float:
        if self._predictor is None:
            return float("nan")
        model, dist, m, s, scaling = self._predictor
        phi = dist._phi(contexts)
        z = scipy.linalg.solve_triangular(dist.chol, (thetas - dist.mean(contexts)).T, lower=True).T
        y = scaling(returns)
        r2 = r2_score(model(z, self._psi(phi, m, s)), y, np.zeros(len(y)) if self.generation_offsets else None)
        self._schedule_entropy_loss(r2)
        return r2

    def _update(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray) -> dict[str, float]:
        old = self.dist
        r2_next = self._adapt(thetas, returns, contexts)
        new_rows = [thetas, contexts, returns, np.full(len(returns), float(self.generation))]
        self._pool = [np.concatenate([a, b])[-self.pool_size :] for a, b in zip(self._pool, new_rows, strict=True)]
        x, ctx, ret, gen = self._pool
        groups = gen if self.generation_offsets else None
        ctx_group = repeated_context_groups(ctx)
        if ctx_group is not None:  # repeated contexts: one intercept each (a free context value)
            groups = ctx_group
        standardized = standardize_returns(ret, groups)
        if standardized is None:
            self._predictor = None
            return {"entropy_loss": self.entropy_loss}
        y, scaling = standardized
        phi = old._phi(ctx)
        m, s = self.feature_scale()
        z = scipy.linalg.solve_triangular(old.chol, (x - old.mean(ctx)).T, lower=True).T
        psi = self._psi(phi, m, s)
        if too_few_contexts(phi):  # no context terms from them
            psi = np.zeros_like(psi)
        model = fit_contextual_quadratic(z, psi, y, self.ridge, groups, diagonal=self.model == "diagonal")
        d = self.dim
        entropy_bound = 0.5 * d * (np.log(2 * np.pi) + 1.0) - self.entropy_loss
        psi_now = self._psi(old._phi(contexts), m, s)
        lin = model.lin + psi_now @ model.cross.T  # a + B psi(c) for the generation's contexts
        sol = solve_more_dual(model.quad, lin, self.epsilon, entropy_bound, init=(self.eta, self.omega))
        self.eta, self.omega = sol.eta, sol.omega
        # mu'(c) - M phi(c) = L F^-1 (a + B psi(c)) / (eta + omega), psi = (phi_1: - m) / s: linear in phi(c)
        new_cov = np.diag(sol.cov) if sol.cov.ndim == 1 else sol.cov
        shift = old.chol @ new_cov / (sol.eta + sol.omega)
        delta = np.concatenate(
            [(shift @ (model.lin - model.cross @ (m / s)))[:, None], shift @ model.cross / s[None, :]], axis=1
        )
        fitted = ContextualGaussian(
            old.gain + delta, chol=cholesky(old.chol @ new_cov @ old.chol.T), features=old.features
        )
        # the dual is solved numerically: guarantee both bounds exactly
        self.dist, t_mean, t_cov = interpolate_contextual(old, fitted, contexts, self.epsilon, self.entropy_loss, ctx)
        self._predictor = (model, old, m, s, scaling)
        self._record_entropy_loss(old.entropy() - self.dist.entropy())
        return {
            "eta": sol.eta,
            "omega": sol.omega,
            "entropy_loss": self.entropy_loss,
            "model_r2_out_of_sample": r2_next,
            "mean_step": t_mean,
            "cov_step": t_cov,
        }

    def _extra_state(self) -> dict[str, Any]:
        state = super()._extra_state()
        state["pool"] = [a.copy() for a in self._pool]
        state["predictor"] = self._predictor
        return state

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self.model = "full"  # states written before the diagonal model existed
        super()._load_extra_state({"model": "full", **state})
        self._pool = [np.asarray(a) for a in state["pool"]]
        predictor = state["predictor"]
        if predictor is not None and len(predictor) == 6:  # written before the winsorised scaling: plain z-scores
            *head, offset, scale = predictor
            predictor = (*head, ReturnScaling(0.0, 1.0, float("inf"), float(offset), float(scale)))
        self._predictor = predictor
