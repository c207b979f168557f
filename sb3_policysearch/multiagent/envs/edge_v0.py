"""Edge (the lecture's swarm task): agents form edges, pairs at a distance within a band, without crowding.

Team reward per step: ``(edges - crowded pairs) / n_agents``, an edge being a pair at a distance in
``[edge_min, edge_max]`` and a crowded pair one closer than ``too_close``. Observations: 3 bump sensors and a 2-D
histogram over distance and bearing of the agents in range (or, with ``observation="embedding"``, the neighbour
set). The agents start uniformly in the square. See :class:`~sb3_policysearch.multiagent.envs.swarm.SwarmEnv`.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from sb3_policysearch.multiagent.envs.swarm import SwarmEnv

__all__ = ["EdgeEnv", "parallel_env"]


class EdgeEnv(SwarmEnv):
    """Edge.

    :param edge_min: an edge's shortest length (centre to centre).
    :param edge_max: an edge's longest length.
    :param too_close: pairs closer than this cost 1 each.
    :param kwargs: :class:`~sb3_policysearch.multiagent.envs.swarm.SwarmEnv`'s.
    """

    metadata: ClassVar[dict[str, Any]] = {**SwarmEnv.metadata, "name": "edge_v0"}
    density_side = 2.0

    def __init__(self, edge_min: float = 1.0, edge_max: float = 1.5, too_close: float = 0.75, **kwargs: Any):
        super().__init__(**kwargs)
        if not 0 < too_close <= edge_min < edge_max:
            raise ValueError(f"need 0 < too_close <= edge_min < edge_max, got {too_close}, {edge_min}, {edge_max}")
        self.edge_min, self.edge_max, self.too_close = float(edge_min), float(edge_max), float(too_close)

    def _after_move(self) -> None:
        i, j = np.triu_indices(self.n_agents, k=1)
        d = self.dist[i, j]
        edge = (d >= self.edge_min) & (d <= self.edge_max)
        self._edges = np.stack([i[edge], j[edge]], axis=1)
        self._n_crowded = int((d < self.too_close).sum())

    def _reward(self, actions: np.ndarray) -> float:
        return (self._edges.shape[0] - self._n_crowded) / self.n_agents

    def _info(self) -> dict[str, Any]:
        return {"edges": int(self._edges.shape[0]), "crowded": self._n_crowded}

    def _links(self) -> np.ndarray:
        return self._edges


def parallel_env(**kwargs: Any) -> EdgeEnv:
    """Edge as a PettingZoo ``ParallelEnv`` (``n_agents=...``, ``max_cycles=...``, ``render_mode=...``,
    ``observation=...`` and the task's sizes).

    :param kwargs: :class:`EdgeEnv`'s.
    :return: the env.
    """
    return EdgeEnv(**kwargs)
