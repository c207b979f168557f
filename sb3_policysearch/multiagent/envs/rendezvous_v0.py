"""Rendezvous (Hüttenrauch, Šošić & Neumann, JMLR 2019): agents with local sensing gather in one place.

Team reward per step: ``-(mean distance between agents) / world_size - action_cost * mean |a|^2``. The default
``comm_range`` is half the square's side, so that an agent sees part of the swarm, not all of it. Observations: 3
bump sensors and a 2-D histogram over distance and bearing of the agents in range (or, with
``observation="embedding"``, the neighbour set, each with its relative heading). The agents start uniformly in
the square.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from sb3_policysearch.multiagent.envs.swarm import SwarmEnv

__all__ = ["RendezvousEnv", "parallel_env"]


class RendezvousEnv(SwarmEnv):
    """Rendezvous.

    :param action_cost: weight of the mean squared action in the reward.
    :param kwargs: :class:`~sb3_policysearch.multiagent.envs.swarm.SwarmEnv`'s.
    """

    metadata: ClassVar[dict[str, Any]] = {**SwarmEnv.metadata, "name": "rendezvous_v0"}
    comm_range_share = 0.5

    def __init__(self, action_cost: float = 1e-3, **kwargs: Any):
        super().__init__(**kwargs)
        if not (np.isfinite(action_cost) and action_cost >= 0):
            raise ValueError(f"action_cost must be finite and >= 0, got {action_cost}")
        self.action_cost = float(action_cost)

    def _after_move(self) -> None:
        i, j = np.triu_indices(self.n_agents, k=1)
        self.mean_distance = float(self.dist[i, j].mean())

    def _reward(self, actions: np.ndarray) -> float:
        cost = self.action_cost * float(np.mean(np.sum(np.clip(actions, -1, 1) ** 2, axis=1)))
        return -self.mean_distance / self.world_size - cost

    def _info(self) -> dict[str, Any]:
        return {"mean_distance": self.mean_distance}


def parallel_env(**kwargs: Any) -> RendezvousEnv:
    """Rendezvous as a PettingZoo ``ParallelEnv`` (``n_agents=...``, ``max_cycles=...``, ``render_mode=...``,
    ``observation=...`` and the task's sizes).

    :param kwargs: :class:`RendezvousEnv`'s.
    :return: the env.
    """
    return RendezvousEnv(**kwargs)
