"""Contextual episodic search: ``pi(theta | c) = N(theta | M phi(c), Sigma)`` (the lecture's "Adaptation of
Skills"), with contextual REPS (Kupcsik, Deisenroth, Peters & Neumann 2013)."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
import scipy.optimize

from sb3_policysearch.search.duals import largest_feasible_step
from sb3_policysearch.search.gaussian import ContextualGaussian, default_context_features
from sb3_policysearch.search.linalg import cholesky
from sb3_policysearch.search.surrogate import quadratic_features
from sb3_policysearch.search.utils import check_returns, check_thetas

__all__ = ["ContextualREPSOptimizer", "ContextualSearchOptimizer", "contextual_reps_dual"]


class ContextualSearchOptimizer:
    """Base of the contextual optimizers: ``ask(contexts)`` draws one candidate per context,
    ``tell(thetas, returns, contexts)`` updates ``M`` and ``Sigma``. Returns are maximised.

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
        self.population_size = int(population_size or max(16, 2 * (dim + n_features)))
        self.rng = np.random.default_rng(seed)
        self.generation = 0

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
        stats = self._update(thetas, returns, contexts)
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
        for key in self.state_attributes:
            setattr(self, key, state[key])


def contextual_reps_dual(
    params: np.ndarray, returns: np.ndarray, phi: np.ndarray, epsilon: float
) -> tuple[float, np.ndarray]:
    """Dual of contextual REPS with a linear context value baseline ``V(c) = v' phi(c)``:

    ``g(eta, v) = eta eps + v' mean(phi) + eta log mean_i exp((R_i - v' phi_i) / eta)``,

    gradient ``(eps + log(...) - sum_i p_i A_i / eta,  mean(phi) - sum_i p_i phi_i)``, ``A_i = R_i - v' phi_i``.

    :param params: ``[log eta, v]``.
    :param returns: returns ``(n,)`` (normalised).
    :param phi: context features ``(n, f)``.
    :param epsilon: expected-KL bound.
    :return: ``(g, grad)`` with the ``eta`` entry taken with respect to ``log eta``.
    """
    eta, v = float(np.exp(params[0])), params[1:]
    adv = returns - phi @ v
    amax = float(np.max(adv))
    e = np.exp((adv - amax) / eta)
    s = float(np.mean(e))
    p = e / np.sum(e)
    lse = amax / eta + np.log(s)
    g = eta * epsilon + float(np.mean(phi, axis=0) @ v) + eta * lse
    d_eta = epsilon + lse - float(p @ adv) / eta
    d_v = np.mean(phi, axis=0) - p @ phi
    return g, np.concatenate([[d_eta * eta], d_v])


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
    :param value_features: features of the context value baseline ``V(c)``: ``"linear"`` (``phi(c)``, as Kupcsik
        et al.; default) or ``"quadratic"`` (``[1, c, c_i c_j]``, for returns that depend on squared distances to
        a goal; more baseline parameters to fit from one generation). The baseline removes what the context
        alone explains, so that candidates are weighted by what their parameters add.
    """

    name = "contextual_reps"
    state_attributes: ClassVar[tuple[str, ...]] = ("epsilon", "entropy_loss", "ridge", "value_features", "_dual")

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
        ridge: float = 1e-6,
        value_features: str = "linear",
    ):
        super().__init__(
            dim, context_dim, mean=mean, sigma=sigma, seed=seed, population_size=population_size, features=features
        )
        if epsilon <= 0:
            raise ValueError("epsilon must be > 0")
        if value_features not in ("linear", "quadratic"):
            raise ValueError(f"value_features must be 'linear' or 'quadratic', got {value_features!r}")
        self.epsilon, self.entropy_loss, self.ridge = float(epsilon), entropy_loss, float(ridge)
        self.value_features = value_features
        self._dual: np.ndarray | None = None

    def _update(self, thetas: np.ndarray, returns: np.ndarray, contexts: np.ndarray) -> dict[str, float]:
        phi = self.dist._phi(contexts)
        scale = float(np.std(returns))
        if scale <= 1e-12 * max(1.0, float(np.max(np.abs(returns)))):
            return {}
        r = (returns - np.mean(returns)) / scale
        phi_v = phi if self.value_features == "linear" else quadratic_features(contexts)
        # standardise the baseline features (the constant stays), so that the dual is well conditioned
        sd_v = phi_v[:, 1:].std(axis=0) + 1e-12
        phi_v = np.concatenate([phi_v[:, :1], (phi_v[:, 1:] - phi_v[:, 1:].mean(axis=0)) / sd_v], axis=1)
        n_v = phi_v.shape[1]
        x0 = self._dual if self._dual is not None and self._dual.shape[0] == n_v + 1 else np.zeros(n_v + 1)
        res = scipy.optimize.minimize(
            contextual_reps_dual,
            x0,
            args=(r, phi_v, self.epsilon),
            jac=True,
            method="L-BFGS-B",
            bounds=[(np.log(1e-6), np.log(1e6))] + [(None, None)] * n_v,
        )
        self._dual = res.x.copy()
        eta, v = float(np.exp(res.x[0])), res.x[1:]
        adv = r - phi_v @ v
        p = np.exp((adv - adv.max()) / eta)
        p /= p.sum()
        # weighted ML: M = (Phi' P Phi + ridge I)^-1 Phi' P Theta, Sigma = weighted residual covariance
        wphi = phi * p[:, None]
        gain = np.linalg.solve(phi.T @ wphi + self.ridge * np.eye(phi.shape[1]), wphi.T @ thetas).T
        resid = thetas - phi @ gain.T
        cov = (resid * p[:, None]).T @ resid / max(1.0 - float(p @ p), 1e-12)
        old = self.dist
        fitted = ContextualGaussian(gain, chol=cholesky(cov), features=old.features)
        self.dist, step = _interpolate_contextual(old, fitted, contexts, self.epsilon, self.entropy_loss)
        return {"eta": eta * scale, "step_fraction": step, "effective_samples": float(1.0 / np.sum(p**2))}


def _interpolate_contextual(
    old: ContextualGaussian, new: ContextualGaussian, contexts: np.ndarray, epsilon: float, gamma: float | None
) -> tuple[ContextualGaussian, float]:
    """Largest ``t`` on ``M_t = M + t (M' - M)``, ``Sigma_t = (1-t) Sigma + t Sigma'`` meeting both bounds
    (expected KL convex in ``t``, entropy concave: bisection)."""
    h_min = None if gamma is None else old.entropy() - gamma

    def at(t: float) -> ContextualGaussian:
        return ContextualGaussian(
            old.gain + t * (new.gain - old.gain),
            chol=cholesky((1 - t) * old.cov + t * new.cov),
            features=old.features,
        )

    def feasible(g: ContextualGaussian) -> bool:
        return g.expected_kl(old, contexts) <= epsilon and (h_min is None or g.entropy() >= h_min)

    if feasible(new):
        return new, 1.0
    t = largest_feasible_step(lambda t: feasible(at(t)))
    return at(t), t
