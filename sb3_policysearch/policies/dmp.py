"""Discrete dynamic movement primitives (Ijspeert, Nakanishi, Hoffmann, Pastor & Schaal, Neural Computation 2013)
as a policy for episodic search.

Per degree of freedom, in the phase time ``s = t / duration`` (so ``tau = 1``), eq. (2.1)-(2.3) of the paper:

    dz/ds = alpha_z (beta_z (g - y) - z) + f(x),     dy/ds = z,     dx/ds = -alpha_x x,
    f(x) = alpha_z beta_z * x * amp * sum_i psi_i(x) w_i / sum_i psi_i(x),   psi_i(x) = exp(-h_i (x - c_i)^2)

with ``beta_z = alpha_z / 4`` (critically damped), ``g = y_0 + goal`` (the goal relative to where the episode
starts) and ``amp = 1`` (``forcing_scale="none"``: a weight is a shift of the attractor in position units) or
``g - y_0`` (``"goal"``: the paper's scaling, the shape stretches with the movement). The forcing term is
scaled by ``alpha_z beta_z`` so that weights are in the units of the positions and ``sigma`` in the same units.

The transformation system is linear in ``(y - g, z)``: each env step advances it exactly (the matrix exponential
of the system with the forcing term held at its value at mid-step), so the discrete trajectory has no
integration drift and, with zero weights, approaches the goal without overshoot for any step size.
The searched parameters are ``weights`` ``(n_dof, n_basis)`` and, with ``learn_goal``, ``goal`` ``(n_dof,)``;
both start at zero (the primitive holds still where the episode starts). :meth:`DMPPolicy.fit` sets them from
a demonstration by locally weighted regression (eq. 2.4).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_policysearch.policies.primitives import MovementPrimitivePolicy, normalized_rbf
from sb3_policysearch.policies.time_indexed import Params, check_number

__all__ = ["DMPPolicy"]

FORCING_SCALES = ("none", "goal")
#: ``keyframes`` are sampled at every step up to this many steps, at this many equally spaced points beyond
MAX_KEYFRAME_SAMPLES = 2000
#: and at fewer when the fit's arrays (samples x (n_basis + 4 n_dof)) would exceed this many elements
MAX_FIT_ELEMENTS = 10_000_000


class DMPPolicy(MovementPrimitivePolicy):
    """A discrete DMP per degree of freedom, played through a tracking law (see
    :mod:`sb3_policysearch.policies.primitives` for the degrees of freedom, the observation entries and the laws).

    :param observation_space: Box, or Dict of Boxes.
    :param action_space: Box.
    :param lr_schedule: unused (SB3's policy signature).
    :param horizon: the episode length in steps (the episodic algorithms pass the env's time limit).
    :param n_basis: basis functions per degree of freedom.
    :param alpha_z: the spring's damping (``beta_z = alpha_z / 4``).
    :param alpha_x: the canonical system's decay (the phase is ``exp(-alpha_x)`` at the movement's end).
    :param learn_goal: search the goal offsets too (else they stay as :meth:`fit` or zero set them).
    :param forcing_scale: ``"none"`` or ``"goal"`` (see the module docstring).
    :param keyframes: a demonstration to start from, as rows ``[step, offset_1, ..., offset_n_dof]``: each degree
        of freedom's offset from its value at the episode's start (the tracked positions from where the episode
        starts, the open-loop entries from ``open_loop_start``) at that step, linearly interpolated between rows
        and held after the last; the first row is step 0 with zero offsets, steps increase and end by ``duration``
        (at least 2). The weights and
        goal are fitted to it (:meth:`fit`) when the policy is built: a scripted demonstration that a zoo entry
        can hold (e.g. ``[[0, 0, 0, 0, 0], [120, 0.11, 0, -0.1, 0], [240, 0.11, 0, -0.185, 2], ...]``).
    :param kwargs: the degrees of freedom and the tracking law (:class:`MovementPrimitivePolicy`).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Any = None,
        horizon: int | None = None,
        n_basis: int = 10,
        alpha_z: float = 25.0,
        alpha_x: float = 4.0,
        learn_goal: bool = True,
        forcing_scale: str = "none",
        keyframes: list[list[float]] | None = None,
        **kwargs: Any,
    ):
        super().__init__(observation_space, action_space, lr_schedule, horizon=horizon, n_basis=n_basis, **kwargs)
        if forcing_scale not in FORCING_SCALES:
            raise ValueError(f"forcing_scale must be one of {FORCING_SCALES}, got {forcing_scale!r}")
        check_number(alpha_z, "alpha_z", 0.0, 1e3, open_low=True)
        check_number(alpha_x, "alpha_x", 0.0, 50.0, open_low=True)
        if not isinstance(learn_goal, bool):
            raise ValueError(f"learn_goal must be True or False, got {learn_goal!r}")
        self.alpha_z, self.alpha_x = float(alpha_z), float(alpha_x)
        self.beta_z = self.alpha_z / 4.0
        self.learn_goal, self.forcing_scale = bool(learn_goal), forcing_scale
        d, b = self.n_dof, self.n_basis
        self.state_dim = 1 + 3 * d  # t, y_0, y, z
        self.weights = nn.Parameter(th.zeros(d, b))
        if self.learn_goal:
            self.goal = nn.Parameter(th.zeros(d))
        else:
            self.register_buffer("goal", th.zeros(d))
        # basis centres equally spaced in time, widths so that neighbours cross at exp(-1)
        times = np.linspace(0.0, 1.0, b) if b > 1 else np.array([0.5])
        self.centers = np.exp(-self.alpha_x * times)
        gaps = np.abs(np.diff(self.centers))
        gaps = np.append(gaps, gaps[-1]) if b > 1 else np.array([1.0])
        self.widths = 4.0 / gaps**2
        # one env step of the linear system d(y - g, z)/ds = A (y - g, z) + (0, 1) f, exactly (zero-order hold)
        step = 1.0 / self.duration
        a = np.array([[0.0, 1.0], [-self.alpha_z * self.beta_z, -self.alpha_z]])
        augmented = np.zeros((3, 3))
        augmented[:2, :2], augmented[1, 2] = a, 1.0
        transition = scipy.linalg.expm(augmented * step)
        self._phi, self._gamma = transition[:2, :2], transition[:2, 2]
        self._kwargs.update(
            alpha_z=self.alpha_z, alpha_x=self.alpha_x, learn_goal=self.learn_goal, forcing_scale=forcing_scale
        )
        if keyframes is not None:
            demo = self.keyframe_demo(keyframes)
            self._kwargs["keyframes"] = np.asarray(keyframes, dtype=np.float64).tolist()
            self.fit(demo)

    def keyframe_demo(self, keyframes: Any) -> np.ndarray:
        """The demonstration that ``keyframes`` describe (see the class docstring), at the env steps.

        :param keyframes: rows ``[step, offset_1, ..., offset_n_dof]`` (a list of lists of numbers).
        :return: positions relative to the start, ``(duration + 1, n_dof)`` at the env steps (at
            :data:`MAX_KEYFRAME_SAMPLES` + 1 equally spaced points for a longer primitive).
        :raises ValueError: for rows of the wrong length, non-finite values, a first row that is not step 0 with
            zero offsets, or steps that do not increase strictly and end by ``duration``.
        """
        numbers = isinstance(keyframes, (list, tuple)) and all(
            isinstance(row, (list, tuple))
            and all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in row)
            for row in keyframes
        )
        try:
            rows = np.asarray(keyframes, dtype=np.float64) if numbers else np.zeros((0, 0))
        except (TypeError, ValueError, OverflowError):
            rows = np.zeros((0, 0))
        if rows.ndim != 2 or rows.shape[1] != 1 + self.n_dof or rows.shape[0] < 1 or rows.shape[0] > 10_000:
            raise ValueError(
                f"keyframes must be 1 to 10000 rows [step, one offset per degree of freedom ({self.n_dof}: the "
                f"tracked positions, then the open-loop entries)], got {str(keyframes)[:80]}"
            )
        steps = rows[:, 0]
        if not np.all(np.isfinite(rows)):
            raise ValueError("keyframes contain NaN or inf")
        if self.duration < 2:
            raise ValueError(f"keyframes need a primitive of at least 2 steps, this one's duration is {self.duration}")
        if steps[0] != 0 or np.any(np.diff(steps) <= 0) or steps[-1] > self.duration:
            raise ValueError(
                f"keyframe steps must start at 0, increase strictly and end by the duration ({self.duration}), got "
                f"{steps.tolist()[:20]}"
            )
        if np.any(rows[0, 1:] != 0):
            raise ValueError(
                f"the first keyframe is the start: its offsets must be 0 (the primitive starts where the episode "
                f"does), got {rows[0, 1:].tolist()[:20]}"
            )
        samples = min(self.duration, MAX_KEYFRAME_SAMPLES, MAX_FIT_ELEMENTS // (self.n_basis + 4 * self.n_dof))
        if samples < 2:
            raise ValueError(
                f"keyframes: fitting {self.n_dof} degrees of freedom x {self.n_basis} basis functions would take "
                f"more than {MAX_FIT_ELEMENTS:,} elements per sample: track fewer entries or use fewer basis functions"
            )
        if np.min(np.diff(steps), initial=np.inf) < self.duration / samples:
            raise ValueError(
                f"keyframes closer than {self.duration / samples:g} steps apart would fall between the "
                f"{samples + 1} points this primitive's demo is sampled at: spread them, or fit() a demo"
            )
        grid = np.linspace(0.0, self.duration, samples + 1)
        return np.stack([np.interp(grid, steps, rows[:, 1 + j]) for j in range(self.n_dof)], axis=1)

    # ------------------------------------------------------------------ the primitive
    def _goal(self, params: Params) -> np.ndarray:
        if self.learn_goal:
            return params["goal"]
        return self.goal.detach().cpu().double().numpy()[None]

    def forcing(self, phase: np.ndarray, weights: np.ndarray, amplitude: np.ndarray) -> np.ndarray:
        """The forcing term ``f(x)`` (module docstring).

        :param phase: ``x`` ``(n,)``.
        :param weights: ``(1 or n, n_dof, n_basis)``.
        :param amplitude: ``amp`` ``(1 or n, n_dof)``.
        :return: ``(n, n_dof)``.
        """
        psi = normalized_rbf(phase, self.centers, self.widths)
        mix = np.matmul(weights, psi[:, :, None])[:, :, 0]
        return self.alpha_z * self.beta_z * phase[:, None] * amplitude * mix

    def _amplitude(self, goal: np.ndarray) -> np.ndarray:
        return goal if self.forcing_scale == "goal" else np.ones_like(goal)

    def initial_state_from(self, start: np.ndarray, params: Params) -> np.ndarray:
        n, d = start.shape[0], self.n_dof
        state = np.zeros((n, self.state_dim))
        state[:, 1 : 1 + d] = start
        state[:, 1 + d : 1 + 2 * d] = start
        return state

    def advance_desired(self, state: np.ndarray, params: Params) -> tuple[np.ndarray, np.ndarray]:
        d = self.n_dof
        t = state[:, 0]
        start, y, z = state[:, 1 : 1 + d], state[:, 1 + d : 1 + 2 * d], state[:, 1 + 2 * d :]
        offset = self._goal(params)
        goal = start + offset
        phase = np.exp(-self.alpha_x * (t + 0.5) / self.duration)  # the forcing term at mid-step
        f = self.forcing(phase, params["weights"], self._amplitude(offset))
        e = y - goal
        (p00, p01), (p10, p11) = self._phi
        g0, g1 = self._gamma
        e_next = p00 * e + p01 * z + g0 * f
        z_next = p10 * e + p11 * z + g1 * f
        y[:] = e_next + goal
        z[:] = z_next
        state[:, 0] = t + 1.0
        return y.copy(), z_next / (self.duration * self.dt)

    def parameter_activations(self, steps: int) -> np.ndarray:
        """A weight ``w_db`` acts through its basis function, ``psi_b(x) / sum psi (x) x`` at the step's mid-phase
        (the forcing term's factor); a goal offset acts at every step.

        :param steps: the steps ``0 .. steps-1``.
        :return: ``(dim, steps)``, the weights row by row, then the goal offsets (with ``learn_goal``).
        """
        phase = np.exp(-self.alpha_x * (np.arange(steps) + 0.5) / self.duration)
        basis = (normalized_rbf(phase, self.centers, self.widths) * phase[:, None]).T  # (n_basis, steps)
        rows = [np.tile(basis, (self.n_dof, 1))]
        if self.learn_goal:
            rows.append(np.ones((self.n_dof, steps)))
        return np.concatenate(rows)

    # ------------------------------------------------------------------ imitation
    def fit(self, demo: np.ndarray) -> DMPPolicy:
        """Set the weights (and the goal offsets) from a demonstrated trajectory by locally weighted regression
        (Ijspeert et al. 2013, eq. 2.4): per basis ``w_i = sum_k psi_i(x_k) xi_k f_k / sum_k psi_i(x_k) xi_k^2``
        with the target ``f_k = y''_k - alpha_z (beta_z (g - y_k) - y'_k)`` (derivatives in phase time by finite
        differences) and ``xi_k = alpha_z beta_z x_k amp``.

        On a model's policy (``model.policy.fit(demo)``) the next ``learn`` starts the search there (with a
        warning; ``model.set_actor_vector(model.get_actor_vector())`` does it at once); a fitted policy can also
        seed a new model: ``CMAES(DMPPolicy, env, init_policy=policy)``.

        :param demo: positions ``(L, n_dof)`` (or ``(L,)`` for one degree of freedom), ``L >= 3`` samples equally
            spaced over the movement's duration (``L = duration + 1`` samples it at the env steps).
        :return: the policy.
        :raises ValueError: for a demo of the wrong shape or with non-finite values.
        """
        y = np.asarray(demo, dtype=np.float64)
        if y.ndim == 1:
            y = y[:, None]
        if y.ndim != 2 or y.shape[1] != self.n_dof or y.shape[0] < 3:
            raise ValueError(
                f"fit() takes a demo of shape (L >= 3, n_dof={self.n_dof}): one column per degree of freedom "
                f"(the tracked positions, then the open-loop entries), got shape {np.shape(demo)}"
            )
        if not np.all(np.isfinite(y)):
            raise ValueError("fit(): the demo contains NaN or inf")
        s = np.linspace(0.0, 1.0, y.shape[0])
        ds = s[1] - s[0]
        yd = np.gradient(y, ds, axis=0, edge_order=2)
        ydd = np.gradient(yd, ds, axis=0, edge_order=2)
        start, goal = y[0], y[-1]
        target = ydd - self.alpha_z * (self.beta_z * (goal - y) - yd)
        phase = np.exp(-self.alpha_x * s)
        psi = np.exp(-self.widths * (phase[:, None] - self.centers) ** 2)  # (L, n_basis), unnormalised
        amp = self._amplitude(goal - start)
        xi = self.alpha_z * self.beta_z * phase[:, None] * amp  # (L, n_dof)
        num = np.einsum("kb,kd,kd->db", psi, xi, target)
        den = np.einsum("kb,kd->db", psi, xi**2)
        weights = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-300)
        if not (
            np.all(np.isfinite(weights)) and np.all(np.abs(weights) < 1e30) and np.all(np.abs(goal - start) < 1e30)
        ):
            raise ValueError("fit(): the demo's values or derivatives overflow the primitive (scale the demo down)")
        with th.no_grad():
            self.weights.copy_(th.as_tensor(weights, dtype=self.weights.dtype))
            self.goal.copy_(th.as_tensor(goal - start, dtype=self.goal.dtype))
        return self
