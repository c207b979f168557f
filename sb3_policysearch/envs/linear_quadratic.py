"""A finite-horizon linear-quadratic system: the task on which MOTO's answer is known in closed form.

``x_{t+1} = A x_t + B u_t + w_t`` with ``w_t ~ N(0, W)``, ``x_0 ~ N(mu_0, Sigma_0)``, and the reward of step
``t`` the negative quadratic cost of the action and of the state it leads to,

``r_t = -(x_{t+1}' Q x_{t+1} + u_t' R u_t)``,

for ``horizon`` steps (the env truncates itself there). The optimal controller is time-varying linear,
``u_t = K_t x_t``, from the Riccati recursion (:func:`riccati_gains`), and the expected return of any
time-varying linear controller ``u_t = K_t x_t + k_t`` is exact by moment propagation
(:func:`linear_policy_return`): the tests and ``benchmarks/moto.py`` measure MOTO against both.

Defaults: a point mass on a line (``x = (position, velocity)``, force ``u``, ``dt = 0.1``), started near 1 m and
driven to rest at 0, 50 steps. Every matrix is a ``gym.make`` keyword argument and an attribute of the unwrapped
env (``A``, ``B``, ``Q``, ``R``, ``noise_cov``, ``init_mean``, ``init_cov``, ``horizon``). The action space is
``Box(-action_bound, action_bound)`` with a bound (default 1000) far beyond any action the task needs: a
linear-quadratic problem has no action limits, but SB3 needs finite bounds.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["LinearQuadraticEnv", "linear_policy_return", "register_linear_quadratic_env", "riccati_gains"]

#: the largest state or action dimension the env accepts (matrices are dense)
MAX_DIM = 100


def register_linear_quadratic_env() -> None:
    """Register ``LinearQuadratic-v0`` (it truncates at its own ``horizon``, so the id has no ``TimeLimit``)."""
    if "LinearQuadratic-v0" not in gym.registry:
        gym.register(id="LinearQuadratic-v0", entry_point="sb3_policysearch.envs.linear_quadratic:LinearQuadraticEnv")


def _matrix(value: Any, what: str, shape: tuple[int, int], psd: bool = False, pd: bool = False) -> np.ndarray:
    m = np.asarray(value, dtype=np.float64)
    if m.ndim == 0 and shape[0] == shape[1]:
        m = float(m) * np.eye(shape[0])
    if m.shape != shape or not np.all(np.isfinite(m)):
        raise ValueError(f"{what} must be a finite {shape[0]}x{shape[1]} matrix, got shape {m.shape}")
    if psd or pd:
        if not np.allclose(m, m.T, rtol=1e-10, atol=1e-12):
            raise ValueError(f"{what} must be symmetric")
        low = float(np.linalg.eigvalsh(m)[0])
        scale = max(float(np.abs(m).max()), 1e-300)
        if (pd and not low > 0) or (psd and low < -1e-10 * scale):
            raise ValueError(
                f"{what} must be positive {'definite' if pd else 'semi-definite'}; its smallest eigenvalue is {low:.3g}"
            )
        m = 0.5 * (m + m.T)
    return m


class LinearQuadraticEnv(gym.Env[np.ndarray, np.ndarray]):
    """The linear-quadratic system (module docstring).

    :param A: state transition ``(n, n)`` (default: the point mass' ``[[1, dt], [0, 1]]``).
    :param B: input matrix ``(n, m)`` (default ``[[dt^2 / 2], [dt]]``).
    :param Q: state cost, positive semi-definite ``(n, n)`` (default ``diag(1, 0.1)``).
    :param R: action cost, positive definite ``(m, m)`` (default ``0.01``).
    :param noise_cov: covariance ``W`` of the transition noise, positive semi-definite (default ``1e-6 I``: 1 mm
        per step for the point mass).
    :param init_mean: mean of ``x_0`` (default ``(1, 0)``).
    :param init_cov: covariance of ``x_0``, positive semi-definite (default ``diag(0.1, 0.1)``).
    :param horizon: steps per episode.
    :param dt: the point mass' time step (used by the default ``A`` and ``B`` only).
    :param action_bound: the action space's bound (actions are clipped to it by the algorithms, not by the env).
    :param render_mode: ``"rgb_array"`` (the first state entry as a dot on a line from -2 to 2) or None.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        A: Any = None,
        B: Any = None,
        Q: Any = None,
        R: Any = None,
        noise_cov: Any = None,
        init_mean: Any = None,
        init_cov: Any = None,
        horizon: int = 50,
        dt: float = 0.1,
        action_bound: float = 1000.0,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or not 1 <= horizon <= 10**6:
            raise ValueError(f"horizon must be an integer in [1, 1e6], got {horizon!r}")
        for what, number in (("dt", dt), ("action_bound", action_bound)):
            if isinstance(number, bool) or not (isinstance(number, (int, float)) and 0 < number < np.inf):
                raise ValueError(f"{what} must be a positive finite number, got {number!r}")
        a = np.array([[1.0, dt], [0.0, 1.0]]) if A is None else np.asarray(A, dtype=np.float64)
        if a.ndim != 2 or a.shape[0] != a.shape[1] or not 1 <= a.shape[0] <= MAX_DIM:
            raise ValueError(f"A must be a square matrix of size 1 to {MAX_DIM}, got shape {a.shape}")
        n = a.shape[0]
        b = np.array([[0.5 * dt**2], [dt]]) if B is None else np.asarray(B, dtype=np.float64)
        if b.ndim != 2 or b.shape[0] != n or not 1 <= b.shape[1] <= MAX_DIM:
            raise ValueError(f"B must be a matrix with {n} rows (the states) and 1 to {MAX_DIM} columns, got {b.shape}")
        m = b.shape[1]
        self.A = _matrix(a, "A", (n, n))
        self.B = _matrix(b, "B", (n, m))
        self.Q = _matrix(
            np.diag([1.0, 0.1]) if Q is None and n == 2 else (np.eye(n) if Q is None else Q), "Q", (n, n), psd=True
        )
        self.R = _matrix(0.01 * np.eye(m) if R is None else R, "R", (m, m), pd=True)
        self.noise_cov = _matrix(1e-6 * np.eye(n) if noise_cov is None else noise_cov, "noise_cov", (n, n), psd=True)
        mean0 = (np.array([1.0, 0.0]) if n == 2 else np.ones(n)) if init_mean is None else init_mean
        self.init_mean = np.asarray(mean0, dtype=np.float64).reshape(-1)
        if self.init_mean.shape != (n,) or not np.all(np.isfinite(self.init_mean)):
            raise ValueError(f"init_mean must be a finite vector of {n} states, got {np.shape(mean0)}")
        self.init_cov = _matrix(0.1 * np.eye(n) if init_cov is None else init_cov, "init_cov", (n, n), psd=True)
        self.horizon = int(horizon)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float64)
        self.action_space = spaces.Box(-float(action_bound), float(action_bound), shape=(m,), dtype=np.float64)
        self._noise_factor = _psd_factor(self.noise_cov)
        self._init_factor = _psd_factor(self.init_cov)
        self.x = self.init_mean.copy()
        self.t = 0

    @property
    def time_limit(self) -> int:
        """The steps after which the env truncates its episodes (read by the algorithms: the id has no
        ``TimeLimit``)."""
        return self.horizon

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Draw ``x_0 ~ N(init_mean, init_cov)``.

        :param seed: reseeds the env's generator.
        :param options: unused.
        :return: the first state and an empty info.
        """
        super().reset(seed=seed)
        self.x = self.init_mean + self._init_factor @ self.np_random.standard_normal(self.init_mean.size)
        self.t = 0
        return self.x.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``u``: ``x' = A x + B u + w``, reward ``-(x'' Q x' + u' R u)``.

        :param action: ``u`` ``(m,)``.
        :return: the next state, the reward, ``terminated`` (always False), ``truncated`` (at the horizon) and an
            empty info.
        :raises ValueError: for an action of the wrong shape or with NaN/inf.
        :raises RuntimeError: after the episode's end.
        """
        if self.t >= self.horizon:
            raise RuntimeError("the episode has ended (truncated at the horizon): call reset()")
        u = np.asarray(action, dtype=np.float64).reshape(-1)
        if u.shape != (self.B.shape[1],) or not np.all(np.isfinite(u)):
            raise ValueError(f"action must be finite with shape ({self.B.shape[1]},), got {np.shape(action)}")
        noise = self._noise_factor @ self.np_random.standard_normal(self.x.size)
        self.x = self.A @ self.x + self.B @ u + noise
        self.t += 1
        reward = -float(self.x @ self.Q @ self.x + u @ self.R @ u)
        return self.x.copy(), reward, False, self.t >= self.horizon, {}

    def render(self) -> np.ndarray | None:
        """The first state entry (the point mass' position) as a red dot on a line from -2 to 2, the target 0
        marked.

        :return: ``(32, 256, 3)`` uint8 with ``render_mode="rgb_array"``, else None.
        """
        if self.render_mode != "rgb_array":
            return None
        image = np.full((32, 256, 3), 255, dtype=np.uint8)
        image[15:17, :] = 160
        image[8:24, 127:129] = (40, 170, 60)
        col = int(np.clip((self.x[0] + 2.0) / 4.0 * 255, 0, 255))
        image[10:22, max(col - 5, 0) : col + 6] = (220, 40, 40)
        return image


def _psd_factor(cov: np.ndarray) -> np.ndarray:
    """A square root ``F`` with ``F F' = cov`` of a positive semi-definite matrix (eigendecomposition: a Cholesky
    factor does not exist for singular covariances)."""
    values, vectors = np.linalg.eigh(cov)
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def riccati_gains(env: LinearQuadraticEnv) -> tuple[np.ndarray, float]:
    """The optimal controller ``u_t = K_t x_t`` and its expected return, by the backward Riccati recursion.

    With ``V_{t+1}(x) = -x' P_{t+1} x - c_{t+1}`` (``P_T = 0``) and ``S = Q + P_{t+1}``, the step's expected value
    ``-(A x + B u)' S (A x + B u) - u' R u - tr(S W)`` is maximised by ``K_t = -(R + B' S B)^-1 B' S A``, and
    ``P_t = A' S (A + B K_t)``, ``c_t = c_{t+1} + tr(S W)``.

    :param env: the (unwrapped) env.
    :return: gains ``(T, m, n)`` and ``E[sum_t r_t] = -(mu_0' P_0 mu_0 + tr(P_0 Sigma_0) + c_0)``.
    """
    a, b, q, r, w = env.A, env.B, env.Q, env.R, env.noise_cov
    n, m = b.shape
    gains = np.zeros((env.horizon, m, n))
    p, c = np.zeros((n, n)), 0.0
    for t in reversed(range(env.horizon)):
        s = q + p
        gains[t] = -np.linalg.solve(r + b.T @ s @ b, b.T @ s @ a)
        p = a.T @ s @ (a + b @ gains[t])
        p = 0.5 * (p + p.T)
        c += float(np.sum(s * w))
    expected = -(float(env.init_mean @ p @ env.init_mean) + float(np.sum(p * env.init_cov)) + c)
    return gains, expected


def linear_policy_return(env: LinearQuadraticEnv, gains: np.ndarray, offsets: np.ndarray | None = None) -> float:
    """The exact expected return of ``u_t = K_t x_t + k_t`` (its deterministic part), by propagating the state's
    mean and covariance: ``x_{t+1} ~ N((A + B K_t) mu_t + B k_t, (A + B K_t) Sigma_t (A + B K_t)' + W)``.

    :param env: the (unwrapped) env.
    :param gains: ``K_t`` ``(T, m, n)``.
    :param offsets: ``k_t`` ``(T, m)`` (None: zeros).
    :return: ``E[sum_t r_t]``.
    """
    a, b, q, r, w = env.A, env.B, env.Q, env.R, env.noise_cov
    offsets = np.zeros(gains.shape[:2]) if offsets is None else offsets
    mean, cov = env.init_mean.copy(), env.init_cov.copy()
    total = 0.0
    for t in range(env.horizon):
        u_mean = gains[t] @ mean + offsets[t]
        u_cov = gains[t] @ cov @ gains[t].T
        closed = a + b @ gains[t]
        mean = closed @ mean + b @ offsets[t]
        cov = closed @ cov @ closed.T + w
        total -= float(mean @ q @ mean + np.sum(q * cov) + u_mean @ r @ u_mean + np.sum(r * u_cov))
    return total
