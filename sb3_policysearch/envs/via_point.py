"""The via-point reaching task of the lecture: a planar arm of ``n_links`` position-controlled joints whose hand
must pass a via-point at a given step and end at a goal.

- State: the joint angles ``q`` (0 is along the x axis, each angle relative to the previous link) and their
  velocities ``dq = (q_t - q_{t-1}) / dt``; the arm starts stretched along the x axis (``q = 0``), its base at the
  origin, its links ``link_length`` long (total reach 1 m with the defaults).
- Action: the joint angles of the next step (ideal position control: ``q_{t+1} = clip(a, -pi, pi)``), the
  ``"position"`` tracking law of the movement primitives.
- Reward per step: ``-action_cost * |ddq|^2`` (the squared joint accelerations), minus
  ``distance_weight * |hand - via_point|^2`` at step ``via_point_step`` and ``distance_weight * |hand - goal|^2``
  at the last step. The episode is truncated after ``horizon`` steps (the env counts them itself, as robosuite's
  envs do: ``gym.make(..., horizon=N)`` changes it); the last step's ``info`` carries ``via_point_distance`` and
  ``goal_distance`` in metres, and ``is_success`` (both within ``success_distance``).
- :class:`ContextualViaPointReachingEnv` draws the goal per episode uniformly from ``goal_low``-``goal_high``
  and shows it: its observations are a Dict of ``observation`` (``q, dq``) and ``desired_goal``, the context of
  contextual REPS/MORE (``context="desired_goal"``).

The kinematics are numpy (forward kinematics by cumulative angle sums), about 10 µs per step.
"""

from __future__ import annotations

import itertools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["ContextualViaPointReachingEnv", "ViaPointReachingEnv", "register_via_point_envs"]


def register_via_point_envs() -> None:
    """Register ``ViaPointReaching-v0`` and ``ContextualViaPointReaching-v0`` (they truncate at their own
    ``horizon``, so the ids have no ``TimeLimit``)."""
    for env_id, entry in (
        ("ViaPointReaching-v0", "ViaPointReachingEnv"),
        ("ContextualViaPointReaching-v0", "ContextualViaPointReachingEnv"),
    ):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=f"sb3_policysearch.envs.via_point:{entry}")


def _point(value: Any, what: str) -> np.ndarray:
    point = np.asarray(value, dtype=np.float64)
    if point.shape != (2,) or not np.all(np.isfinite(point)):
        raise ValueError(f"{what} must be a finite point (x, y) in metres, got {value!r}")
    return point


class ViaPointReachingEnv(gym.Env[np.ndarray, np.ndarray]):
    """The via-point task (module docstring).

    :param n_links: joints (and links).
    :param link_length: each link's length (m); None: ``1 / n_links``.
    :param horizon: steps per episode.
    :param dt: seconds per step.
    :param via_point: the via-point (m).
    :param via_point_step: the step at which the hand should be there (None: ``horizon // 2``).
    :param goal: the goal (m).
    :param distance_weight: weight of the squared distances.
    :param action_cost: weight of the squared joint accelerations.
    :param success_distance: ``is_success`` when both distances are below it (m).
    :param render_mode: ``"rgb_array"`` or None.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(
        self,
        n_links: int = 5,
        link_length: float | None = None,
        horizon: int = 100,
        dt: float = 0.01,
        via_point: tuple[float, float] = (0.5, 0.5),
        via_point_step: int | None = None,
        goal: tuple[float, float] = (0.0, 0.7),
        distance_weight: float = 1e4,
        action_cost: float = 1e-5,
        success_distance: float = 0.01,
        render_mode: str | None = None,
    ):
        if int(n_links) < 1 or int(horizon) < 1 or not float(dt) > 0:
            raise ValueError(f"n_links and horizon must be >= 1 and dt > 0, got {n_links}, {horizon}, {dt}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.n_links, self.horizon, self.dt = int(n_links), int(horizon), float(dt)
        self.link_length = 1.0 / self.n_links if link_length is None else float(link_length)
        self.via_point = _point(via_point, "via_point")
        self.via_point_step = self.horizon // 2 if via_point_step is None else int(via_point_step)
        if not 1 <= self.via_point_step <= self.horizon:
            raise ValueError(f"via_point_step must be in [1, horizon={self.horizon}], got {self.via_point_step}")
        self.goal = _point(goal, "goal")
        self.distance_weight, self.action_cost = float(distance_weight), float(action_cost)
        self.success_distance = float(success_distance)
        checks = {
            "link_length": self.link_length > 0,
            "distance_weight": self.distance_weight >= 0,
            "action_cost": self.action_cost >= 0,
            "success_distance": self.success_distance > 0,
            "dt": self.dt >= 1e-6,
        }
        values = [self.link_length, self.distance_weight, self.action_cost, self.success_distance, self.dt]
        bad = [name for name, ok in checks.items() if not ok] + (
            [] if np.all(np.isfinite(values)) else ["(not finite)"]
        )
        if bad:
            raise ValueError(
                f"{', '.join(bad)}: link_length, success_distance > 0, the weights >= 0, dt >= 1e-6 s, all finite"
            )
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt)}
        n = self.n_links
        max_speed = 2 * np.pi / self.dt
        high = np.concatenate([np.full(n, np.pi), np.full(n, max_speed)]).astype(np.float32)
        self.observation_space: spaces.Space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-np.pi, np.pi, shape=(n,), dtype=np.float32)
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.t = 0
        self._via_distance = float("nan")
        self._trace: list[np.ndarray] = []

    @property
    def time_limit(self) -> int:
        """The steps after which the env truncates its episodes (its ``horizon``; read by the episodic engine,
        as the ids have no ``TimeLimit``)."""
        return self.horizon

    # ------------------------------------------------------------------ kinematics
    def joint_positions(self, q: np.ndarray | None = None) -> np.ndarray:
        """The base, the joints and the hand in the plane.

        :param q: joint angles (None: the current ones).
        :return: ``(n_links + 1, 2)``, the hand last.
        """
        angles = np.cumsum(self.q if q is None else np.asarray(q, dtype=np.float64))
        steps = self.link_length * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        return np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])

    def hand(self, q: np.ndarray | None = None) -> np.ndarray:
        """The hand's position.

        :param q: joint angles (None: the current ones).
        :return: ``(2,)``.
        """
        return self.joint_positions(q)[-1]

    # ------------------------------------------------------------------ gym API
    def _obs(self) -> Any:
        return np.concatenate([self.q, self.dq]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Start an episode with the arm stretched along the x axis, at rest.

        :param seed: reseeds the env's generator (the contextual task's goals).
        :param options: unused.
        :return: the first observation and an empty info.
        """
        super().reset(seed=seed)
        self.q = np.zeros(self.n_links)
        self.dq = np.zeros(self.n_links)
        self.t = 0
        self._via_distance = float("nan")
        self._trace = [self.hand()]
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Move the joints to ``action`` (clipped to [-pi, pi]).

        :param action: the joint angles of the next step ``(n_links,)``.
        :return: observation, reward, ``terminated`` (always False), ``truncated`` (at the horizon) and info (the
            distances and ``is_success`` at the last step).
        :raises ValueError: for an action of the wrong shape or with NaN/inf.
        :raises RuntimeError: after the episode's end.
        """
        if self.t >= self.horizon:
            raise RuntimeError("the episode has ended (truncated at the horizon): call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.n_links,):
            raise ValueError(f"action has shape {np.shape(action)}, expected ({self.n_links},)")
        if not np.all(np.isfinite(a)):
            raise ValueError("action contains NaN or inf")
        q_next = np.clip(a, -np.pi, np.pi)
        dq_next = (q_next - self.q) / self.dt
        ddq = (dq_next - self.dq) / self.dt
        self.q, self.dq = q_next, dq_next
        self.t += 1
        hand = self.hand()
        self._trace.append(hand)
        reward = -self.action_cost * float(ddq @ ddq)
        info: dict[str, Any] = {}
        if self.t == self.via_point_step:
            self._via_distance = float(np.linalg.norm(hand - self.via_point))
            reward -= self.distance_weight * self._via_distance**2
        truncated = self.t >= self.horizon
        if truncated:
            goal_distance = float(np.linalg.norm(hand - self.goal))
            reward -= self.distance_weight * goal_distance**2
            info.update(
                via_point_distance=self._via_distance,
                goal_distance=goal_distance,
                is_success=bool(max(self._via_distance, goal_distance) < self.success_distance),
            )
        return self._obs(), reward, False, truncated, info

    def render(self) -> np.ndarray | None:
        """The arm, the hand's path, the via-point (blue) and the goal (green), as an RGB image.

        :return: ``(256, 256, 3)`` uint8 with ``render_mode="rgb_array"``, else None.
        """
        if self.render_mode != "rgb_array":
            return None
        size = 256
        reach = self.link_length * self.n_links * 1.1
        image = np.full((size, size, 3), 255, dtype=np.uint8)

        def pixels(points: np.ndarray) -> np.ndarray:
            xy = (np.asarray(points) / reach + 1.0) * 0.5 * (size - 1)
            return np.stack([size - 1 - xy[:, 1], xy[:, 0]], axis=1).round().astype(int).clip(0, size - 1)

        def draw_path(points: np.ndarray, color: tuple[int, int, int], width: int) -> None:
            for a, b in itertools.pairwise(points):
                line = a + np.linspace(0.0, 1.0, 64)[:, None] * (b - a)
                for r, c in pixels(line):
                    image[max(r - width, 0) : r + width + 1, max(c - width, 0) : c + width + 1] = color

        def draw_dot(point: np.ndarray, color: tuple[int, int, int]) -> None:
            ((r, c),) = pixels(point[None])
            image[max(r - 4, 0) : r + 5, max(c - 4, 0) : c + 5] = color

        if len(self._trace) > 1:
            draw_path(np.array(self._trace), (200, 120, 120), 0)
        draw_dot(self.via_point, (40, 80, 220))
        draw_dot(self.goal, (40, 170, 60))
        draw_path(self.joint_positions(), (40, 40, 40), 1)
        return image


class ContextualViaPointReachingEnv(ViaPointReachingEnv):
    """:class:`ViaPointReachingEnv` with the goal drawn per episode and observed (the context).

    :param goal_low: the goal region's lower corner (m).
    :param goal_high: its upper corner (m).
    :param kwargs: those of :class:`ViaPointReachingEnv` (except ``goal``).
    """

    def __init__(
        self, goal_low: tuple[float, float] = (-0.2, 0.6), goal_high: tuple[float, float] = (0.2, 0.8), **kwargs: Any
    ):
        if "goal" in kwargs:
            raise ValueError("the contextual task draws its goal from goal_low-goal_high: pass those, not goal")
        super().__init__(**kwargs)
        self.goal_low = _point(goal_low, "goal_low")
        self.goal_high = _point(goal_high, "goal_high")
        if np.any(self.goal_low > self.goal_high):
            raise ValueError(f"goal_low {goal_low} and goal_high {goal_high} must be 2-D corners with low <= high")
        base = self.observation_space
        assert isinstance(base, spaces.Box)
        self.observation_space = spaces.Dict(
            {
                "observation": base,
                "desired_goal": spaces.Box(self.goal_low.astype(np.float32), self.goal_high.astype(np.float32)),
            }
        )

    def _obs(self) -> Any:
        return {"observation": super()._obs(), "desired_goal": self.goal.astype(np.float32)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Draw the episode's goal, then start as :meth:`ViaPointReachingEnv.reset`.

        :param seed: reseeds the env's generator.
        :param options: unused.
        :return: the first observation and an empty info.
        """
        gym.Env.reset(self, seed=seed)
        self.goal = self.np_random.uniform(self.goal_low, self.goal_high)
        return super().reset(options=options)
