"""What the movement primitives share: which observation entries they track, which action entries they drive,
and the tracking law from a desired trajectory to actions.

A movement primitive (:class:`~sb3_policysearch.policies.dmp.DMPPolicy`,
:class:`~sb3_policysearch.policies.promp.ProMPPolicy`) produces a desired trajectory ``y_d(t)`` for ``n_dof``
degrees of freedom: ``m`` *tracked* ones, read from observation entries (the robot's joint angles or its
end-effector position) and started where the robot is, and ``k`` *open-loop* ones (a gripper command) whose
desired value is the action itself. Per step, :class:`MovementPrimitivePolicy` maps the desired position at the
next step (and velocity) to the actions with one of three laws, for the action entries ``action_indices``:

- ``"position"``: ``a = y_d(t+1)``, absolute targets (position-controlled joints);
- ``"delta"``: ``a = gain * (y_d(t+1) - y) / action_scale``, the displacement to the next desired position in
  action units (Cartesian delta controllers: robosuite's ``OSC_POSE``/``OSC_POSITION`` take 0.05 m per unit
  action, Fetch's 0.05 m; ``action_scale=0.05``);
- ``"pd"``: ``a = gain * (y_d(t+1) - y) + kd * (v_d(t+1) - v)``, with ``v`` read from ``velocity_indices`` and
  ``v_d`` the primitive's velocity in units per second (``dt`` seconds per env step): joint torque or velocity
  controllers.

Action entries that no degree of freedom drives are 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_policysearch.policies.time_indexed import (
    MAX_HORIZON,
    Obs,
    ObservationEntries,
    Params,
    TimeIndexedPolicy,
    check_int,
    check_number,
)

__all__ = ["MAX_BASIS", "TRACKING_LAWS", "MovementPrimitivePolicy", "normalized_rbf"]

#: the tracking laws (see the module docstring)
TRACKING_LAWS = ("position", "delta", "pd")
#: the most basis functions per degree of freedom (a bound checked before anything is allocated)
MAX_BASIS = 10_000
#: the most searched weights a primitive may have (``n_dof * n_basis``): bounds what a checkpoint's spaces and
#: ``n_basis`` can make it allocate
MAX_WEIGHTS = 1_000_000


def normalized_rbf(phase: np.ndarray, centers: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """Normalised radial basis functions ``psi_i(x) / sum_j psi_j(x)``, ``psi_i(x) = exp(-h_i (x - c_i)^2)``.

    :param phase: phases ``(n,)``.
    :param centers: ``c`` ``(n_basis,)``.
    :param widths: ``h`` ``(n_basis,)``.
    :return: ``(n, n_basis)``, rows summing to 1.
    """
    log_psi = -widths * (phase[:, None] - centers) ** 2
    log_psi -= log_psi.max(axis=1, keepdims=True)  # far from every centre the ratio stays defined
    psi = np.exp(log_psi)
    return psi / psi.sum(axis=1, keepdims=True)


def _index_list(value: Any, what: str) -> list[int] | None:
    """A list of distinct integer indices (None stays None; one integer is a list of one).

    :raises ValueError: for non-integer entries (bools, floats, strings are refused, not coerced) or repeats.
    """
    if value is None:
        return None
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        value = [value]
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ValueError(f"{what} must be a list of integer indices, got {str(value)[:80]!r}")
    out = list(value)
    if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and abs(int(v)) < 2**62 for v in out):
        raise ValueError(f"{what} must be a list of integer indices, got {str(out)[:80]}")
    if len(set(out)) != len(out):
        raise ValueError(f"{what}={str(out)[:80]} repeats an index")
    return [int(v) for v in out]


class MovementPrimitivePolicy(TimeIndexedPolicy):
    """Base of the movement-primitive policies: degrees of freedom, observation entries and the tracking law.

    :param observation_space: Box, or Dict of Boxes.
    :param action_space: Box.
    :param lr_schedule: unused (SB3's policy signature).
    :param horizon: the episode length in steps (the episodic algorithms pass the env's time limit).
    :param n_basis: basis functions per degree of freedom.
    :param duration: steps the movement takes (None: ``horizon``); after it the primitive holds its goal.
    :param position_key: the Dict entry holding the tracked positions (None: ``"observation"`` for a Dict
        space, as in Gymnasium-Robotics; must be None for a Box space).
    :param position_indices: the tracked positions within that entry (None: its first ``m`` entries, with
        ``m`` the action entries not driven open-loop).
    :param action_indices: the action entries the tracked degrees of freedom drive, in order (None: the first
        ``m``).
    :param tracking: ``"position"``, ``"delta"`` or ``"pd"`` (see the module docstring).
    :param gain: the law's gain (``"delta"``: the fraction of the error closed per step; ``"pd"``: ``kp``).
    :param action_scale: ``"delta"``: position units per unit action.
    :param velocity_indices: ``"pd"``: the tracked velocities within ``position_key``'s entry (None: no
        damping term).
    :param kd: ``"pd"``: the velocity gain.
    :param dt: seconds per env step (the primitive's velocities are per second).
    :param open_loop_actions: action entries driven open-loop by extra degrees of freedom (a gripper).
    :param open_loop_start: their value at the start of each episode (one per entry, or one for all).
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Any = None,
        horizon: int | None = None,
        n_basis: int = 10,
        duration: int | None = None,
        position_key: str | None = None,
        position_indices: list[int] | None = None,
        action_indices: list[int] | None = None,
        tracking: str = "position",
        gain: float = 1.0,
        action_scale: float = 1.0,
        velocity_indices: list[int] | None = None,
        kd: float = 0.0,
        dt: float = 1.0,
        open_loop_actions: list[int] | None = None,
        open_loop_start: float | list[float] = 0.0,
    ):
        super().__init__(observation_space, action_space, horizon)  # type: ignore[arg-type]
        n_basis = check_int(n_basis, "n_basis", 1, MAX_BASIS)
        if tracking not in TRACKING_LAWS:
            raise ValueError(f"tracking must be one of {TRACKING_LAWS}, got {tracking!r}")
        if duration is not None:
            duration = check_int(duration, "duration (steps; None: the horizon)", 1, MAX_HORIZON)
        check_number(gain, "gain")
        check_number(kd, "kd")
        check_number(action_scale, "action_scale", 0.0, open_low=True)
        check_number(dt, "dt", 0.0, open_low=True)
        self.n_basis = n_basis
        self.duration = self.horizon if duration is None else int(duration)
        self.tracking = tracking
        self.gain, self.kd = float(gain), float(kd)
        self.action_scale, self.dt = float(action_scale), float(dt)
        open_loop = _index_list(open_loop_actions, "open_loop_actions") or []
        if position_key is None and isinstance(observation_space, spaces.Dict):
            position_key = "observation"
        n_tracked = self.action_dim - len(open_loop)
        indices = _index_list(position_indices, "position_indices")
        if indices is None:
            if n_tracked < 1:
                raise ValueError(
                    f"every action entry is open-loop ({open_loop}): a primitive needs at least one tracked position"
                )
            indices = list(range(n_tracked))
        self.positions = ObservationEntries(observation_space, indices, position_key, "position_indices")
        act = _index_list(action_indices, "action_indices")
        if act is None:
            free = [i for i in range(self.action_dim) if i not in open_loop]
            act = free[: self.positions.size]
        if len(act) != self.positions.size:
            raise ValueError(
                f"{self.positions.size} tracked positions (position_indices) drive {len(act)} action entries "
                f"(action_indices={act}): give one action entry per position"
            )
        driven = act + open_loop
        if len(set(driven)) != len(driven) or min(driven, default=0) < 0 or max(driven, default=0) >= self.action_dim:
            raise ValueError(
                f"action_indices {act} and open_loop_actions {open_loop} must be distinct entries of the "
                f"{self.action_dim} actions"
            )
        self.velocities = None
        velocity_list = _index_list(velocity_indices, "velocity_indices")
        if velocity_list is not None:
            self.velocities = ObservationEntries(observation_space, velocity_list, position_key, "velocity_indices")
            if self.velocities.size != self.positions.size:
                raise ValueError("velocity_indices must list one velocity per tracked position")
        self.tracked_actions = np.asarray(act, dtype=np.int64)
        self.open_loop_actions = np.asarray(open_loop, dtype=np.int64)
        start = np.asarray(open_loop_start, dtype=np.float64).reshape(-1)
        if start.size not in (1, len(open_loop)) or not np.all(np.isfinite(start)):
            raise ValueError(
                f"open_loop_start must be one finite value or one per open-loop action ({len(open_loop)}), got "
                f"{open_loop_start!r}"
            )
        self.open_loop_start = np.array(np.broadcast_to(start, (len(open_loop),)))
        self.n_tracked = self.positions.size
        self.n_dof = self.n_tracked + len(open_loop)
        if self.n_dof * self.n_basis > MAX_WEIGHTS:
            raise ValueError(
                f"{type(self).__name__}: {self.n_dof} degrees of freedom x {self.n_basis} basis functions is more "
                f"than {MAX_WEIGHTS:,} weights: track fewer entries or use fewer basis functions"
            )
        self._kwargs = dict(
            n_basis=self.n_basis,
            duration=duration,
            position_key=position_key,
            position_indices=indices,
            action_indices=act,
            tracking=tracking,
            gain=self.gain,
            action_scale=self.action_scale,
            velocity_indices=velocity_list,
            kd=self.kd,
            dt=self.dt,
            open_loop_actions=open_loop,
            open_loop_start=self.open_loop_start.tolist(),
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(self._kwargs)
        return data

    def start_positions(self, obs: Obs) -> np.ndarray:
        """The degrees of freedom's values at the start of an episode: the tracked positions read from the first
        observations, then the open-loop starts.

        :param obs: first observations (a batch of ``n``).
        :return: ``(n, n_dof)``.
        """
        tracked = self.positions.read(obs)
        if not np.all(np.isfinite(tracked)):
            raise ValueError(f"{type(self).__name__}: the tracked positions of the first observation are not finite")
        open_loop = np.broadcast_to(self.open_loop_start, (len(tracked), len(self.open_loop_start)))
        return np.concatenate([tracked, open_loop], axis=1)

    def track(self, obs: Obs, y_desired: np.ndarray, v_desired: np.ndarray) -> np.ndarray:
        """Actions that follow the desired positions and velocities at the next step (the tracking law).

        :param obs: the observations.
        :param y_desired: desired positions ``(n, n_dof)``.
        :param v_desired: desired velocities per second ``(n, n_dof)``.
        :return: outputs ``(n, action_dim)`` before clipping.
        """
        n = y_desired.shape[0]
        out = np.zeros((n, self.action_dim))
        m = self.n_tracked
        target = y_desired[:, :m]
        if self.tracking == "position":
            out[:, self.tracked_actions] = target
        else:
            error = target - self.positions.read(obs)
            if self.tracking == "delta":
                out[:, self.tracked_actions] = self.gain * error / self.action_scale
            else:
                command = self.gain * error
                if self.velocities is not None and self.kd != 0.0:
                    command += self.kd * (v_desired[:, :m] - self.velocities.read(obs))
                out[:, self.tracked_actions] = command
        out[:, self.open_loop_actions] = y_desired[:, m:]
        return out

    def trajectory(self, start: np.ndarray, params: Params | None = None, steps: int | None = None) -> np.ndarray:
        """The desired positions the primitive plays from ``start``, open loop: ``y_d(0) = start, y_d(1), ...``.

        :param start: the degrees of freedom's start ``(n_dof,)``.
        :param params: the parameters (None: the policy's own).
        :param steps: how many steps (None: ``duration``).
        :return: ``(steps + 1, n_dof)``.
        """
        params = self.numpy_params() if params is None else params
        steps = self.duration if steps is None else int(steps)
        state = self.initial_state_from(np.asarray(start, dtype=np.float64)[None], params)
        out = [np.array(start, dtype=np.float64)]
        for _ in range(steps):
            y, _ = self.advance_desired(state, params)
            out.append(y[0].copy())
        return np.stack(out)

    # ------------------------------------------------------------------ the primitive (subclasses)
    def initial_state_from(self, start: np.ndarray, params: Params) -> np.ndarray:
        """State rows for episodes whose degrees of freedom start at ``start``.

        :param start: ``(n, n_dof)``.
        :param params: the parameters.
        :return: ``(n, state_dim)``.
        """
        raise NotImplementedError

    def advance_desired(self, state: np.ndarray, params: Params) -> tuple[np.ndarray, np.ndarray]:
        """Advance the rows one step (in place) and give the desired positions and velocities at the new step.

        :param state: ``(n, state_dim)``.
        :param params: the parameters.
        :return: positions and velocities per second, ``(n, n_dof)`` each.
        """
        raise NotImplementedError

    # ------------------------------------------------------------------ TimeIndexedPolicy
    def initial_state(self, obs: Obs, params: Params) -> np.ndarray:
        return self.initial_state_from(self.start_positions(obs), params)

    def step(self, obs: Obs, state: np.ndarray, params: Params) -> np.ndarray:
        y_desired, v_desired = self.advance_desired(state, params)
        return self.track(obs, y_desired, v_desired)
