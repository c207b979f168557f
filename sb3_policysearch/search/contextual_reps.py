"""Contextual REPS (Kupcsik, Deisenroth, Peters & Neumann 2013) over ``pi(theta | c) = N(theta | M phi(c),
Sigma)``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from sb3_policysearch.search.contextual import (
    ContextualSearchOptimizer,
    interpolate_contextual,
    repeated_context_groups,
    too_few_contexts,
)
from sb3_policysearch.search.duals import solve_reps_dual_with_values
from sb3_policysearch.search.gaussian import ContextualGaussian, default_context_features
from sb3_policysearch.search.linalg import cholesky
from sb3_policysearch.search.surrogate import quadratic_features
from sb3_policysearch.search.utils import copy_history, load_history, mixture_log_weights

__all__ = ["ContextualREPSOptimizer"]


class ContextualREPSOptimizer(ContextualSearchOptimizer):
    """Contextual REPS: the REPS dual with a context value baseline, then a weighted linear regression of
    ``theta`` on ``phi(c)``, and the exact bounds ``E_c[KL(pi(.|c) || pi_old(.|c))] <= epsilon`` and
    ``H(pi) >= H(pi_old) - entropy_loss`` on the fitted distribution (by interpolation towards the old one, as
    in :class:`~sb3_policysearch.search.REPSOptimizer`).

    :param dim: dimension of ``theta``.
    :param context_dim: dimension of ``c``.
    :param mean: initial ``theta``.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation.
    :param features: feature map ``phi``.
    :param epsilon: expected-KL bound.
    :param entropy_loss: entropy-loss bound per update (None: none).
    :param ridge: ridge penalty of the weighted regression of ``M``.
    :param value_features: features of the context value baseline ``V(c)``: ``"auto"`` (default: a free value
        per context when contexts repeat, else as ``"linear"``), ``"linear"`` (``phi(c)``, as Kupcsik et al.;
        ``[1, c]`` when ``phi`` is constant) or ``"quadratic"`` (``[1, c, c_i c_j]``, for returns that depend on
        squared distances to a goal). The baseline removes what the context alone explains, so that candidates
        are weighted by what their parameters add.
    :param n_reuse: earlier generations whose samples are reused with importance weights of
        ``pi_old(theta | c)``.
    """

    name = "contextual_reps"
    state_attributes: ClassVar[tuple[str, ...]] = (
        "epsilon",
        "entropy_loss",
        "ridge",
        "value_features",
        "n_reuse",
        "_dual",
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
        entropy_loss: float | None = 0.1,
        ridge: float = 1.0,
        value_features: str = "auto",
        n_reuse: int = 2,
    ):
        super().__init__(
            dim, context_dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, features=features
        )
        if epsilon <= 0:
            raise ValueError("epsilon must be > 0")
        if value_features not in ("linear", "quadratic", "auto"):
            raise ValueError(f"value_features must be 'auto', 'linear' or 'quadratic', got {value_features!r}")
        self.epsilon, self.entropy_loss, self.ridge = float(epsilon), entropy_loss, float(ridge)
        self.value_features = value_features
        if n_reuse < 0:
            raise ValueError(f"n_reuse must be >= 0, got {n_reuse}")
        self.n_reuse = int(n_reuse)
        self._dual: np.ndarray | None = None
        self._history: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def _update(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray) -> dict[str, float]:
        old = self.dist
        self._history.append((thetas.copy(), returns.copy(), contexts.copy(), old.gain.copy(), old.chol.copy()))
        self._history = self._history[-(self.n_reuse + 1) :]
        x, ret, ctx = (np.concatenate([h[i] for h in self._history]) for i in range(3))
        scale = float(np.std(ret))
        if scale <= 1e-12 * max(1.0, float(np.max(np.abs(ret)))):
            return {}
        r = (ret - np.mean(ret)) / scale
        log_u = None
        if len(self._history) > 1:  # multiple importance sampling of pi_old(theta | c), balance heuristic
            log_q = np.stack(
                [ContextualGaussian(g, chol=c, features=old.features).log_prob(x, ctx) for *_, g, c in self._history]
            )
            log_u = mixture_log_weights(old.log_prob(x, ctx), log_q)
        phi = old._phi(ctx)
        group = repeated_context_groups(ctx)
        if self.value_features == "auto" and group is not None:
            phi_v = np.eye(group.max() + 1)[group]  # repeated contexts: a free value per context
        else:
            if self.value_features == "quadratic":
                phi_v = quadratic_features(ctx)
            else:  # V(c) linear in the mean's features, or in [1, c] when the mean does not depend on c
                phi_v = phi if phi.shape[1] > 1 else default_context_features(ctx)
            # standardise the baseline features (the constant stays), so that the dual is well conditioned
            sd_v = phi_v[:, 1:].std(axis=0) + 1e-12
            phi_v = np.concatenate([phi_v[:, :1], (phi_v[:, 1:] - phi_v[:, 1:].mean(axis=0)) / sd_v], axis=1)
        eta, p, self._dual = solve_reps_dual_with_values(r, phi_v, self.epsilon, log_u, self._dual)
        gain = _weighted_gain(phi, x, p, old.gain, self.ridge, *self.feature_scale())
        resid = x - phi @ gain.T
        cov = (resid * p[:, None]).T @ resid / max(1.0 - float(p @ p), 1e-12)
        fitted = ContextualGaussian(gain, chol=cholesky(cov), features=old.features)
        self.dist, t_mean, t_cov = interpolate_contextual(old, fitted, contexts, self.epsilon, self.entropy_loss, ctx)
        return {"eta": eta * scale, "mean_step": t_mean, "cov_step": t_cov, "effective_samples": 1.0 / float(p @ p)}

    def _extra_state(self) -> dict[str, Any]:
        state = super()._extra_state()
        state["history"] = copy_history(self._history)
        return state

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        super()._load_extra_state(state)
        self._history = load_history(state)  # type: ignore[assignment]


def _weighted_gain(
    phi: np.ndarray,
    thetas: np.ndarray,
    p: np.ndarray,
    old_gain: np.ndarray,
    ridge: float,
    m: np.ndarray,
    s: np.ndarray,
) -> np.ndarray:
    """Weighted ridge regression of ``theta`` on ``phi(c)``, shrunk towards the old ``M``.

    In standardised features ``phi~ = [1, (phi_1: - m) / s]`` (the same linear span; ``m``, ``s`` the moments of
    all contexts seen), ``dM~ = (Phi~' P Phi~ + ridge diag(0, 1, .., 1))^-1 Phi~' P (Theta - Phi M_old')`` with
    the weights ``P`` summing to one: the constant column is the plain weighted mean, and a context coefficient
    moves only as far as the weighted samples support it (ridge ``1`` halves a coefficient backed by unit
    weighted variance). With fewer distinct contexts than features only the constant column moves.
    """
    resid = thetas - phi @ old_gain.T
    if too_few_contexts(phi):  # move the constant only
        delta = np.zeros_like(old_gain)
        delta[:, 0] = p @ resid
        return old_gain + delta
    phi_t = np.concatenate([phi[:, :1], (phi[:, 1:] - m) / s], axis=1)
    penalty = np.full(phi.shape[1], ridge)
    penalty[0] = 1e-12
    wphi = phi_t * p[:, None]
    delta_t = np.linalg.solve(phi_t.T @ wphi + np.diag(penalty), wphi.T @ resid).T
    delta = np.concatenate([delta_t[:, :1] - (delta_t[:, 1:] @ (m / s))[:, None], delta_t[:, 1:] / s], axis=1)
    return old_gain + delta
