"""A mean-embedding features extractor for swarms (Hüttenrauch, Šošić & Neumann, JMLR 2019).

An agent's observation is ``[local | neighbour_1 ... neighbour_m | mask_1 ... mask_m]``: its own features, the
features of each of ``m`` possible neighbours and which of them it observes. Each neighbour's features pass through
one encoder ``phi`` (an MLP shared by all neighbours), and the encodings are averaged over the observed ones:

    ``mu = sum_k mask_k phi(x_k) / max(1, sum_k mask_k)``  (the empirical mean embedding)

The features are ``[local, mu]``, on which SB3's policy and value heads (``net_arch``) act. The mean makes the
policy invariant to the order of the neighbours and defined for any number of them (none observed: ``mu = 0``).
It is an SB3 ``BaseFeaturesExtractor``: ``policy_kwargs=dict(features_extractor_class=MeanEmbeddingExtractor,
features_extractor_kwargs=env.embedding_layout)`` with the swarm envs' ``observation="embedding"``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

__all__ = ["MeanEmbeddingExtractor"]

#: the most encoder layers (a bound on what a checkpoint's kwargs can make it build)
_MAX_LAYERS = 32


class MeanEmbeddingExtractor(BaseFeaturesExtractor):
    """``[local, masked mean of phi(neighbour)]`` from ``[local | neighbours | mask]`` observations.

    :param observation_space: a flat ``Box`` of ``local_dim + n_neighbours * (neighbour_dim + 1)`` entries.
    :param local_dim: the agent's own features (first in the observation).
    :param neighbour_dim: features per neighbour.
    :param n_neighbours: neighbour slots.
    :param embed_arch: the encoder's layer sizes (its last is the embedding's size).
    :param activation_fn: the encoder's activation.
    :raises ValueError: when the space is not a flat Box of that size, or a size is not positive.

    The mask must reach it as 0/1: do not normalise these observations (``VecNormalize`` would shift and scale
    the mask; the episodic algorithms leave ``normalize_obs`` off with this extractor and refuse it when asked).
    """

    #: the episodic engine's normalize_obs would shift and scale the mask
    needs_raw_observations = True

    def __init__(
        self,
        observation_space: spaces.Space,
        local_dim: int,
        neighbour_dim: int,
        n_neighbours: int,
        embed_arch: Sequence[int] = (64, 64),
        activation_fn: type[nn.Module] = nn.ReLU,
    ):
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(
                f"MeanEmbeddingExtractor needs a flat Box observation space, got {observation_space}: use a swarm env "
                "with observation='embedding'"
            )
        if not isinstance(embed_arch, (list, tuple)) or not all(type(w) is int for w in embed_arch):
            raise ValueError(f"embed_arch must be a list or tuple of ints, got {embed_arch!r}")
        if len(embed_arch) > _MAX_LAYERS:
            raise ValueError(f"embed_arch has {len(embed_arch)} layers; at most {_MAX_LAYERS}")
        if local_dim < 0 or neighbour_dim < 1 or n_neighbours < 1 or not embed_arch or min(embed_arch) < 1:
            raise ValueError(
                f"need local_dim >= 0, neighbour_dim >= 1, n_neighbours >= 1 and positive embed_arch sizes, got "
                f"{local_dim}, {neighbour_dim}, {n_neighbours}, {list(embed_arch)}"
            )
        expected = local_dim + n_neighbours * (neighbour_dim + 1)
        if observation_space.shape[0] != expected:
            raise ValueError(
                f"the observation has {observation_space.shape[0]} entries, but local_dim={local_dim}, "
                f"neighbour_dim={neighbour_dim} and n_neighbours={n_neighbours} make {expected} "
                "(local + neighbours * (features + mask)): pass the env's embedding_layout as "
                "features_extractor_kwargs"
            )
        super().__init__(observation_space, features_dim=local_dim + int(embed_arch[-1]))
        self.local_dim, self.neighbour_dim, self.n_neighbours = int(local_dim), int(neighbour_dim), int(n_neighbours)
        layers: list[nn.Module] = []
        width = self.neighbour_dim
        for size in embed_arch:
            layers += [nn.Linear(width, int(size)), activation_fn()]
            width = int(size)
        self.encoder = nn.Sequential(*layers)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        """The features ``[local, mu]``.

        :param observations: ``(batch, obs_dim)``.
        :return: ``(batch, local_dim + embedding size)``.
        """
        local = observations[:, : self.local_dim]
        end = self.local_dim + self.n_neighbours * self.neighbour_dim
        neighbours = observations[:, self.local_dim : end].reshape(-1, self.n_neighbours, self.neighbour_dim)
        mask = observations[:, end:]
        encoded = self.encoder(neighbours)  # (batch, m, embedding)
        total = (encoded * mask.unsqueeze(-1)).sum(dim=1)
        mean = total / mask.sum(dim=1, keepdim=True).clamp(min=1.0)
        return th.cat([local, mean], dim=1)
