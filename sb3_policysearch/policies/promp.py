"""Probabilistic movement primitives (Paraschos, Daniel, Peters & Neumann, NIPS 2013) as a policy for episodic
search.

Per degree of freedom, the desired position is linear in the weights, ``y(s) = b(s)' w`` (eq. 1 of the paper),
with normalised Gaussian basis functions ``b(s)`` of the phase ``s = t / duration`` (centres equally spaced on
``[0, 1]``; after the movement the phase stays at 1 and the primitive holds). With ``relative=True`` the
trajectory is ``y(s) = y_0 + (b(s) - b(0))' w``: it starts where the episode starts, and zero weights hold still.

The ProMP's weight distribution ``w ~ N(mu_w, Sigma_w)`` is the episodic search distribution: the searched vector
is the weights, row by row (``weights[d, i]`` at ``d * n_basis + i``), so a Gaussian search (CMA-ES, MORE, REPS)
over a ``ProMPPolicy`` is a ProMP. :meth:`ProMPPolicy.condition` conditions it on passing through a via-point
at a step, in closed form (eq. 5: the Gaussian conditional of the weights given ``y(t) = y*``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_policysearch.policies.primitives import MovementPrimitivePolicy, normalized_rbf
from sb3_policysearch.policies.time_indexed import Params, check_int, check_number
from sb3_policysearch.search.linalg import condition_gaussian

__all__ = ["ProMPPolicy"]


class ProMPPolicy(MovementPrimitivePolicy):
    """A ProMP per degree of freedom, played through a tracking law (see
    :mod:`sb3_policysearch.policies.primitives` for the degrees of freedom, the observation entries and the laws).

    :param observation_space: Box, or Dict of Boxes.
    :param action_space: Box.
    :param lr_schedule: unused (SB3's policy signature).
    :param horizon: the episode length in steps (the episodic algorithms pass the env's time limit).
    :param n_basis: basis functions per degree of freedom.
    :param bandwidth: each basis function's standard deviation in units of the spacing of the centres.
    :param relative: trajectories relative to the episode's start (else absolute positions).
    :param kwargs: the degrees of freedom and the tracking law (:class:`MovementPrimitivePolicy`).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Any = None,
        horizon: int | None = None,
        n_basis: int = 10,
        bandwidth: float = 1.0,
        relative: bool = True,
        **kwargs: Any,
    ):
        super().__init__(observation_space, action_space, lr_schedule, horizon=horizon, n_basis=n_basis, **kwargs)
        check_number(bandwidth, "bandwidth (in basis spacings)", 1e-2, 1e2)
        if not isinstance(relative, bool):
            raise ValueError(f"relative must be True or False, got {relative!r}")
        self.bandwidth, self.relative = float(bandwidth), bool(relative)
        b = self.n_basis
        self.state_dim = 1 + self.n_dof  # t, y_0
        self.weights = nn.Parameter(th.zeros(self.n_dof, b))
        self.centers = np.linspace(0.0, 1.0, b) if b > 1 else np.array([0.5])
        self.scale = self.bandwidth * (1.0 / (b - 1) if b > 1 else 1.0)
        self._widths = np.full(b, 0.5 / self.scale**2)  # psi_i(s) = exp(-(s - c_i)^2 / (2 scale^2))
        self._origin = self.basis(np.zeros(1))[0][0] if self.relative else np.zeros(b)
        self._kwargs.update(bandwidth=self.bandwidth, relative=self.relative)

    def basis(self, phase: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The normalised basis functions and their derivatives in the phase.

        :param phase: ``s`` ``(n,)``.
        :return: ``b(s)`` and ``db/ds``, ``(n, n_basis)`` each.
        """
        b = normalized_rbf(phase, self.centers, self._widths)
        slope = -(phase[:, None] - self.centers) / self.scale**2  # d log psi_i / ds
        return b, b * (slope - (b * slope).sum(axis=1, keepdims=True))

    def parameter_activations(self, steps: int) -> np.ndarray:
        """A weight ``w_di`` acts on the desired position of the next step by ``|b_i(s) - b_i(0)|`` (relative) or
        ``b_i(s)`` (absolute).

        :param steps: the steps ``0 .. steps-1``.
        :return: ``(dim, steps)``, the weights row by row.
        """
        b, _ = self.basis(np.minimum((np.arange(steps) + 1.0) / self.duration, 1.0))
        return np.tile(np.abs(b - self._origin).T, (self.n_dof, 1))

    def features(self, step: int) -> np.ndarray:
        """``H`` with ``y(step) = H theta`` (relative: ``y(step) - y_0``) for the searched vector ``theta``.

        :param step: the env step (0 is the episode's start).
        :return: ``(n_dof, n_dof * n_basis)``.
        """
        b, _ = self.basis(np.array([min(step / self.duration, 1.0)]))
        return np.kron(np.eye(self.n_dof), b - self._origin)

    def condition(
        self, mean: np.ndarray, cov: np.ndarray, step: int, value: np.ndarray, value_cov: np.ndarray | float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The weight distribution conditioned on the trajectory passing through ``value`` at ``step`` (Paraschos
        et al. 2013, eq. 5): ``mu + K (y* - H mu)``, ``Sigma - K H Sigma``, ``K = Sigma H' (Sigma_y* + H Sigma H')^-1``.

        :param mean: the weight distribution's mean ``(n_dof * n_basis,)`` (a search's ``mean``).
        :param cov: its covariance (a search's ``cov``).
        :param step: the via-point's env step.
        :param value: ``y*`` ``(n_dof,)`` (relative: the displacement from the start).
        :param value_cov: the via-point's covariance ``Sigma_y*``: a matrix, one variance per degree of freedom, or
            one variance for all (0: an exact via-point).
        :return: the conditional mean and covariance.
        :raises ValueError: for a step outside the movement (step 0 of a relative ProMP is its start), shapes that
            do not fit, or non-finite inputs.
        """
        d, dim = self.n_dof, self.n_dof * self.n_basis
        first = 1 if self.relative else 0  # a relative trajectory is at its start at step 0, whatever the weights
        step = check_int(
            step, f"step (the via-point's step, in [{first}, duration={self.duration}])", first, self.duration
        )
        mean = np.asarray(mean, dtype=np.float64)
        cov = np.asarray(cov, dtype=np.float64)
        y = np.asarray(value, dtype=np.float64)
        noise = np.asarray(value_cov, dtype=np.float64)
        if mean.shape != (dim,) or cov.shape != (dim, dim):
            raise ValueError(
                f"condition() takes the weight distribution's mean ({dim},) and covariance ({dim}, {dim}), got "
                f"{mean.shape} and {cov.shape}"
            )
        if y.shape != (d,):
            raise ValueError(
                f"condition() takes a via-point of shape ({d},) (one value per degree of freedom), got {y.shape}"
            )
        if noise.ndim == 0 or noise.shape == (d,):
            noise = np.diag(np.broadcast_to(noise, (d,)))
        if noise.shape != (d, d):
            raise ValueError(
                f"value_cov must be a variance, {d} variances or a ({d}, {d}) covariance, got {noise.shape}"
            )
        if not all(np.all(np.isfinite(a)) for a in (mean, cov, y, noise)):
            raise ValueError("condition(): the mean, covariance, via-point or its covariance holds NaN or inf")
        return condition_gaussian(mean, cov, self.features(step), y, noise)

    # ------------------------------------------------------------------ the primitive
    def initial_state_from(self, start: np.ndarray, params: Params) -> np.ndarray:
        state = np.zeros((start.shape[0], self.state_dim))
        state[:, 1:] = start
        return state

    def advance_desired(self, state: np.ndarray, params: Params) -> tuple[np.ndarray, np.ndarray]:
        state[:, 0] += 1.0
        phase = np.minimum(state[:, 0] / self.duration, 1.0)
        b, db = self.basis(phase)
        weights = params["weights"]
        y = np.matmul(weights, (b - self._origin)[:, :, None])[:, :, 0]
        if self.relative:
            y = y + state[:, 1:]
        moving = (state[:, 0] < self.duration)[:, None]
        v = np.matmul(weights, db[:, :, None])[:, :, 0] * moving / (self.duration * self.dt)
        return y, v
