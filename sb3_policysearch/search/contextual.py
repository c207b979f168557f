"""Contextual episodic search: ``pi(theta | c) = N(theta | M phi(c), Sigma)`` (the lecture's "Adaptation of
Skills"), with contextual REPS (Kupcsik, Deisenroth, Peters & Neumann 2013) and contextual MORE (Tangkaratt et
al. 2017)."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import scipy.linalg

from sb3_policysearch.search.base import StepSizeControl, stop_criteria
from sb3_policysearch.search.duals import (
    contextual_reps_dual,
    project_steps,
    solve_more_dual,
    solve_reps_dual_with_values,
)
from sb3_policysearch.search.gaussian import ContextualGaussian, default_context_features
from sb3_policysearch.search.linalg import bound_std, cholesky
from sb3_policysearch.search.more import adapt_entropy_loss
from sb3_policysearch.search.surrogate import (
    ReturnScaling,
    fit_contextual_quadratic,
    model_features,
    quadratic_features,
    r2_score,
    resolve_model,
    standardize_returns,
)
from sb3_policysearch.search.utils import check_returns, check_thetas, mixture_log_weights, returns_are_flat

__all__ = [
    "ContextualMOREOptimizer",
    "ContextualREPSOptimizer",
    "ContextualSearchOptimizer",
    "contextual_reps_dual",
]


class ContextualSearchOptimizer(StepSizeControl):
    """Base of the contextual optimizers: ``ask(contexts)`` draws one candidate per context,
    ``tell(thetas, returns, contexts)`` updates ``M`` and ``Sigma``. Returns are maximised.

    As :class:`~sb3_policysearch.search.SearchOptimizer`: a generation whose returns are all equal keeps the
    distribution (and the sample pools) unchanged, the step size stays inside the bounds of
    :class:`~sb3_policysearch.search.base.StepSizeControl`, and :meth:`stop` names the termination criteria met.

    :param dim: dimension of ``theta``.
    :param context_dim: dimension of the context ``c``.
    :param mean: initial ``theta`` for every context (``M = [mean, 0]``), default zeros.
    :param sigma: initial standard deviation.
    :param seed: random seed.
    :param population_size: candidates per generation.
    :param features: the feature map ``phi`` (default ``[1, c]``; it must start with the constant).
    """

    name: ClassVar[str] = ""
    contextual: ClassVar[bool] = True
    state_attributes: ClassVar[tuple[str, ...]] = ()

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
    ):
        if dim < 1 or context_dim < 1 or not np.isfinite(sigma) or sigma <= 0:
            raise ValueError("dim and context_dim must be >= 1 and sigma positive")
        self.dim, self.context_dim = int(dim), int(context_dim)
        n_features = features(np.zeros((1, context_dim))).shape[1]
        gain = np.zeros((dim, n_features))
        gain[:, 0] = 0.0 if mean is None else np.asarray(mean, dtype=np.float64).reshape(dim)
        self.dist = ContextualGaussian(gain, chol=sigma * np.eye(dim), features=features)
        self.population_size = int(population_size or self.default_population_size(dim, n_features))
        self.rng = np.random.default_rng(seed)
        self.generation = 0
        self.initial_std = float(sigma)
        #: consecutive generations whose returns were all equal
        self.flat_generations = 0
        # running sums of the non-constant context features [count, sum, sum of squares]: the scale in which
        # ridge penalties and the surrogate's context inputs are expressed (a generation's few contexts may
        # span a tiny range in some direction; their own spread would inflate coefficients there)
        self._n_contexts = 0
        self._feature_sum, self._feature_sq = np.zeros(n_features - 1), np.zeros(n_features - 1)

    @staticmethod
    def default_population_size(dim: int, n_features: int = 2) -> int:
        """``max(16, 2 d + 2 (f - 1))``: the plain ``max(16, 2 d)`` (a full-covariance fit needs more samples
        than dimensions) plus two samples per non-constant context feature of the regression of ``M``.

        :param dim: dimension of ``theta``.
        :param n_features: number of context features ``f`` (with the constant).
        :return: population size.
        """
        return max(16, 2 * dim + 2 * (n_features - 1))

    @property
    def gain(self) -> np.ndarray:
        """The matrix ``M`` (a copy)."""
        return self.dist.gain.copy()

    @property
    def cov(self) -> np.ndarray:
        """The shared covariance."""
        return self.dist.cov

    def set_mean(self, mean: np.ndarray) -> None:
        """Make the mean ``theta`` for every context: ``M = [mean, 0, ..., 0]`` (covariance unchanged).

        :param mean: ``(d,)``.
        """
        arr = np.asarray(mean, dtype=np.float64).reshape(-1)
        if arr.shape[0] != self.dim or not np.all(np.isfinite(arr)):
            raise ValueError(f"mean must be a finite vector of length {self.dim}, got shape {arr.shape}")
        self.dist.gain[:] = 0.0
        self.dist.gain[:, 0] = arr

    def mean_for(self, contexts: np.ndarray) -> np.ndarray:
        """``M phi(c)`` for each context.

        :param contexts: contexts ``(n, k)``.
        :return: means ``(n, d)``.
        """
        return self.dist.mean(self._contexts(contexts, None))

    def feature_scale(self) -> tuple[np.ndarray, np.ndarray]:
        """Mean and standard deviation of the non-constant context features over every context told so far.

        :return: ``(m, s)``, each ``(f - 1,)``.
        """
        n = max(float(self._n_contexts), 1.0)
        mean = self._feature_sum / n
        return mean, np.sqrt(np.maximum(self._feature_sq / n - mean**2, 0.0)) + 1e-8

    def _contexts(self, contexts: np.ndarray | None, n: int | None) -> np.ndarray:
        if contexts is None:
            raise ValueError(f"{type(self).__name__} is contextual: pass contexts of shape (n, {self.context_dim})")
        c = np.asarray(contexts, dtype=np.float64)
        c = c.reshape(-1, self.context_dim) if c.ndim == 1 and self.context_dim > 1 else c.reshape(c.shape[0], -1)
        if c.shape[1] != self.context_dim or (n is not None and c.shape[0] != n) or not np.all(np.isfinite(c)):
            raise ValueError(
                f"contexts must be finite with shape ({'n' if n is None else n}, {self.context_dim}), got {c.shape}"
            )
        return c

    def ask(self, n: int | None = None, contexts: np.ndarray | None = None) -> np.ndarray:
        """One candidate per context, ``theta_i ~ N(M phi(c_i), Sigma)``.

        :param n: ignored (the number of contexts decides).
        :param contexts: contexts ``(n, k)``.
        :return: candidates ``(n, d)``.
        """
        return self.dist.sample(self._contexts(contexts, None), self.rng)

    def tell(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray | None = None) -> dict[str, float]:
        """Update from candidates, their returns and contexts.

        :param thetas: candidates ``(n, d)``.
        :param returns: returns ``(n,)``; larger is better.
        :param contexts: the contexts the candidates were drawn for ``(n, k)``.
        :return: update statistics (``kl`` is the expected KL over the given contexts).
        """
        thetas = check_thetas(thetas, self.dim)
        returns = check_returns(returns, thetas.shape[0])
        contexts = self._contexts(contexts, thetas.shape[0])
        old = copy.deepcopy(self.dist)
        phi = self.dist._phi(contexts)[:, 1:]
        self._n_contexts += phi.shape[0]
        self._feature_sum = self._feature_sum + phi.sum(axis=0)
        self._feature_sq = self._feature_sq + (phi**2).sum(axis=0)
        if returns_are_flat(returns):  # no information: keep the distribution
            self.flat_generations += 1
            stats: dict[str, float] = {"flat": 1.0}
        else:
            self.flat_generations = 0
            stats = self._update(thetas, returns, contexts)
            stats["flat"] = 0.0
            stats["std_clamped"] = float(self._bound_step_size())
        self.generation += 1
        stats.update(
            kl=self.dist.expected_kl(old, contexts),
            entropy=self.dist.entropy(),
            mean_return=float(np.mean(returns)),
            max_return=float(np.max(returns)),
            std=float(np.mean(np.sqrt(np.diag(self.dist.cov)))),
        )
        return stats

    def _update(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray) -> dict[str, float]:
        raise NotImplementedError

    def stop(self) -> list[str]:
        """Termination criteria met (:func:`~sb3_policysearch.search.base.stop_criteria` on ``M`` and ``Sigma``):
        ``"nonfinite"``, ``"tolx"``, ``"tolupsigma"``, ``"flatfitness"``; empty while the search can go on.

        :return: the names of the criteria met.
        """
        return stop_criteria(self.dist.gain, self.dist.chol, self.initial_std, self.flat_generations, self)

    def _bound_step_size(self) -> bool:
        """Clamp the standard deviations along the principal axes of ``Sigma`` (see
        :class:`~sb3_policysearch.search.base.StepSizeControl`).

        :return: whether anything was clamped.
        """
        lo, hi = self.min_std_ratio * self.initial_std, self.max_std_ratio * self.initial_std
        new, _ = bound_std(self.dist.chol, lo, hi, self.max_condition)
        if new is not None:
            self.dist = ContextualGaussian(self.dist.gain, chol=new, features=self.dist.features)
        return new is not None

    def state_dict(self) -> dict[str, Any]:
        """Complete state, deep-copied.

        :return: the state.
        """
        state = {
            "name": self.name,
            "dim": self.dim,
            "context_dim": self.context_dim,
            "generation": self.generation,
            "population_size": self.population_size,
            "gain": self.dist.gain.copy(),
            "chol": self.dist.chol.copy(),
            "rng": copy.deepcopy(self.rng.bit_generator.state),
            "feature_sums": (self._n_contexts, self._feature_sum.copy(), self._feature_sq.copy()),
            "initial_std": self.initial_std,
            "flat_generations": self.flat_generations,
        }
        state.update(copy.deepcopy({k: getattr(self, k) for k in self.state_attributes}))
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict`.

        :param state: the state.
        """
        if (
            state.get("name") != self.name
            or state.get("dim") != self.dim
            or state.get("context_dim") != self.context_dim
        ):
            raise ValueError(f"state of {state.get('name')!r} (dim {state.get('dim')}) does not fit {self.name!r}")
        state = copy.deepcopy(state)
        self.generation = int(state["generation"])
        self.population_size = int(state["population_size"])
        self.dist = ContextualGaussian(
            np.asarray(state["gain"]), chol=np.asarray(state["chol"]), features=self.dist.features
        )
        self.rng.bit_generator.state = state["rng"]
        self.initial_std = float(state.get("initial_std", self.initial_std))
        self.flat_generations = int(state.get("flat_generations", 0))
        n, total, squares = state["feature_sums"]
        self._n_contexts, self._feature_sum, self._feature_sq = int(n), np.asarray(total), np.asarray(squares)
        for key in self.state_attributes:
            setattr(self, key, state[key])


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
        group = _repeated_context_groups(ctx)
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
        self.dist, t_mean, t_cov = _interpolate_contextual(old, fitted, contexts, self.epsilon, self.entropy_loss, ctx)
        return {"eta": eta * scale, "mean_step": t_mean, "cov_step": t_cov, "effective_samples": 1.0 / float(p @ p)}

    def state_dict(self) -> dict[str, Any]:
        """Complete state (with the reused samples), deep-copied.

        :return: the state.
        """
        state = super().state_dict()
        state["history"] = [tuple(a.copy() for a in h) for h in self._history]
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict`.

        :param state: the state.
        """
        super().load_state_dict(state)
        self._history = [tuple(np.asarray(a) for a in h) for h in state.get("history", [])]  # type: ignore[misc]


def _repeated_context_groups(contexts: np.ndarray) -> np.ndarray | None:
    """The index of each row's distinct context when some contexts repeat (candidates that shared a reset
    seed), else None."""
    group = np.unique(contexts, axis=0, return_inverse=True)[1].reshape(-1)
    return group if group.max() + 1 < contexts.shape[0] else None


def _too_few_contexts(phi: np.ndarray) -> bool:
    """Fewer distinct context-feature rows than features: the context coefficients are not determined."""
    return bool(np.unique(phi, axis=0).shape[0] < phi.shape[1])


def _interpolate_contextual(
    old: ContextualGaussian,
    new: ContextualGaussian,
    contexts: np.ndarray,
    epsilon: float,
    gamma: float | None,
    pool_contexts: np.ndarray | None = None,
) -> tuple[ContextualGaussian, float, float]:
    """:func:`~sb3_policysearch.search.duals.project_steps` for ``M_t = M + t_mean (M' - M)``, ``Sigma_t = (1 -
    t_cov) Sigma + t_cov Sigma'`` under the expected KL over ``contexts`` (and, when given, also over the
    contexts of the whole sample pool: a generation's few contexts do not constrain ``M`` in the directions
    they do not span)."""

    def at(t_mean: float, t_cov: float) -> ContextualGaussian:
        return ContextualGaussian(
            old.gain + t_mean * (new.gain - old.gain),
            chol=cholesky((1 - t_cov) * old.cov + t_cov * new.cov),
            features=old.features,
        )

    def kl(g: ContextualGaussian) -> float:
        value = g.expected_kl(old, contexts)
        return value if pool_contexts is None else max(value, g.expected_kl(old, pool_contexts))

    return project_steps(at, kl, lambda g: g.entropy(), epsilon, None if gamma is None else old.entropy() - gamma)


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
    if _too_few_contexts(phi):  # move the constant only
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


class ContextualMOREOptimizer(ContextualSearchOptimizer):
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
    3. the entropy-loss bound follows MORE's rule (:func:`~sb3_policysearch.search.more.adapt_entropy_loss`)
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
        "epsilon",
        "entropy_loss",
        "min_entropy_loss",
        "max_entropy_loss",
        "adapt_entropy",
        "pool_size",
        "ridge",
        "generation_offsets",
        "eta",
        "omega",
        "_last_entropy_loss",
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
        min_entropy_loss = entropy_loss if min_entropy_loss is None else min_entropy_loss
        if epsilon <= 0 or entropy_loss < 0 or min_entropy_loss < 0:
            raise ValueError("epsilon must be > 0 and the entropy-loss bounds >= 0")
        self.epsilon, self.entropy_loss = float(epsilon), float(entropy_loss)
        self.min_entropy_loss = float(min_entropy_loss)
        self.max_entropy_loss = None if max_entropy_loss is None else float(max_entropy_loss)
        self.adapt_entropy = bool(adapt_entropy)
        k = self.dist.gain.shape[1] - 1
        n_features = model_features(dim, self.model) + dim * k + k + k * (k + 1) // 2
        self.pool_size = int(pool_size or max(int(1.5 * n_features), 2 * self.population_size))
        self.ridge = None if ridge is None else float(ridge)
        self.generation_offsets = bool(generation_offsets)
        self.eta, self.omega = 1.0, 1.0
        self._last_entropy_loss = self.entropy_loss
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
        if self.adapt_entropy:
            self.entropy_loss = adapt_entropy_loss(
                self.entropy_loss, r2, self._last_entropy_loss, self.min_entropy_loss, self.max_entropy_loss
            )
        return r2

    def _update(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray) -> dict[str, float]:
        old = self.dist
        r2_next = self._adapt(thetas, returns, contexts)
        new_rows = [thetas, contexts, returns, np.full(len(returns), float(self.generation))]
        self._pool = [np.concatenate([a, b])[-self.pool_size :] for a, b in zip(self._pool, new_rows, strict=True)]
        x, ctx, ret, gen = self._pool
        groups = gen if self.generation_offsets else None
        ctx_group = _repeated_context_groups(ctx)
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
        if _too_few_contexts(phi):  # no context terms from them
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
        self.dist, t_mean, t_cov = _interpolate_contextual(old, fitted, contexts, self.epsilon, self.entropy_loss, ctx)
        self._predictor = (model, old, m, s, scaling)
        self._last_entropy_loss = old.entropy() - self.dist.entropy()
        return {
            "eta": sol.eta,
            "omega": sol.omega,
            "entropy_loss": self.entropy_loss,
            "model_r2_out_of_sample": r2_next,
            "mean_step": t_mean,
            "cov_step": t_cov,
        }

    def state_dict(self) -> dict[str, Any]:
        """Complete state (pool and last model included), deep-copied.

        :return: the state.
        """
        state = super().state_dict()
        state["pool"] = [a.copy() for a in self._pool]
        state["predictor"] = copy.deepcopy(self._predictor)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict`.

        :param state: the state.
        """
        self.model = "full"  # states written before the diagonal model existed
        super().load_state_dict({"model": "full", **state})
        self._pool = [np.asarray(a) for a in state["pool"]]
        predictor = copy.deepcopy(state["predictor"])
        if predictor is not None and len(predictor) == 6:  # written before the winsorised scaling: plain z-scores
            *head, offset, scale = predictor
            predictor = (*head, ReturnScaling(0.0, 1.0, float("inf"), float(offset), float(scale)))
        self._predictor = predictor
