"""Pursuit-evasion (Hüttenrauch, Šošić & Neumann, JMLR 2019): pursuers with local sensing catch an evader.

The evader (a disc like the agents) flees: it steps ``evader_speed`` along the sum of the directions away from
the pursuers within ``comm_range`` (each weighted by ``1 / distance``) and away from the walls within
``comm_range / 4``, and stands still when it senses no pursuer. It is caught when a pursuer's centre comes within
``2 radius + capture_margin`` of its own, which ends the episode for every agent (terminated). Team reward per
step: ``-(distance from the evader to the nearest pursuer) / world_size``. Observations: 3 bump sensors, what the
agent senses of the evader (in range, distance, bearing) and a 2-D histogram over distance and bearing of the
pursuers in range (or, with ``observation="embedding"``, the neighbour set). Everyone starts uniformly in the
square, every pursuer at least ``capture distance + 2 (max_speed + evader_speed)`` from the evader (redrawn until
so).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from sb3_policysearch.multiagent.envs.swarm import SwarmEnv

__all__ = ["PursuitEvasionEnv", "parallel_env"]


class PursuitEvasionEnv(SwarmEnv):
    """Pursuit-evasion.

    :param evader_speed: the evader's step (None: the pursuers' ``max_speed``).
    :param capture_margin: how close beyond touching counts as a capture.
    :param kwargs: :class:`~sb3_policysearch.multiagent.envs.swarm.SwarmEnv`'s.
    """

    metadata: ClassVar[dict[str, Any]] = {**SwarmEnv.metadata, "name": "pursuit_evasion_v0"}
    comm_range_share = 0.5
    n_task_features = 4
    n_extra_bodies = 1

    def __init__(self, evader_speed: float | None = None, capture_margin: float = 0.1, **kwargs: Any):
        super().__init__(**kwargs)
        self.evader_speed = self.max_speed if evader_speed is None else float(evader_speed)
        if not (np.isfinite(self.evader_speed) and self.evader_speed >= 0):
            raise ValueError(f"evader_speed must be finite and >= 0, got {evader_speed}")
        if not (np.isfinite(capture_margin) and capture_margin >= 0):
            raise ValueError(f"capture_margin must be finite and >= 0, got {capture_margin}")
        self.capture_distance = 2 * self.radius + float(capture_margin)

    @property
    def evader(self) -> np.ndarray:
        """The evader's centre ``(2,)``."""
        return self.position[self.n_agents]

    def _place(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        position, heading = super()._place(rng)
        # no capture before the first move: every pursuer starts at least two steps beyond the capture distance
        safe = self.capture_distance + 2 * (self.max_speed + self.evader_speed)
        for _ in range(1000):
            close = np.linalg.norm(position[: self.n_agents] - position[self.n_agents], axis=1) < safe
            if not close.any():
                return position, heading
            position[np.flatnonzero(close)] = rng.uniform(self.radius, self.world_size - self.radius, (close.sum(), 2))
        raise ValueError("no start found with every pursuer out of reach of the evader: use a larger world_size")

    def _move_bodies(self) -> np.ndarray:
        e = self.evader
        away = e[None] - self.position[: self.n_agents]
        d = np.linalg.norm(away, axis=1)
        near = d < self.comm_range
        if not near.any():
            return e[None]
        flee = (away[near] / np.maximum(d[near], 1e-9)[:, None] ** 2).sum(axis=0)
        flee /= max(float(np.linalg.norm(flee)), 1e-12)
        wall = np.zeros(2)
        reach = self.comm_range / 4
        for axis in range(2):  # push off the walls within reach, harder the closer
            low, high = e[axis], self.world_size - e[axis]
            if low < reach:
                wall[axis] += 1.0 - low / reach
            if high < reach:
                wall[axis] -= 1.0 - high / reach
        direction = flee + wall
        norm = float(np.linalg.norm(direction))
        return (e + (self.evader_speed / norm) * direction)[None] if norm > 1e-12 else e[None]

    def _after_move(self) -> None:
        self.nearest = float(np.linalg.norm(self.position[: self.n_agents] - self.evader, axis=1).min())

    def _reward(self, actions: np.ndarray) -> float:
        return -self.nearest / self.world_size

    def _terminated(self) -> bool:
        return self.nearest <= self.capture_distance

    def _task_features(self, dist: np.ndarray, bearing: np.ndarray) -> np.ndarray:
        return self._sense(self.evader)

    def _info(self) -> dict[str, Any]:
        return {"evader_distance": self.nearest, "captured": self.nearest <= self.capture_distance}


def parallel_env(**kwargs: Any) -> PursuitEvasionEnv:
    """Pursuit-evasion as a PettingZoo ``ParallelEnv`` (``n_agents=...``, ``max_cycles=...``,
    ``render_mode=...``, ``observation=...`` and the task's sizes).

    :param kwargs: :class:`PursuitEvasionEnv`'s.
    :return: the env.
    """
    return PursuitEvasionEnv(**kwargs)
