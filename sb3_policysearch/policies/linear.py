"""A linear deterministic actor ``a = W phi(s) + b`` (with bias), the policy of ARS-style parameter search."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

__all__ = ["LinearPolicy"]


class LinearPolicy(BasePolicy):
    """Deterministic linear policy: ``a = clip(W phi(s) + b)`` for Box actions, ``argmax(W phi(s) + b)`` for
    Discrete ones. ``phi`` flattens the observation (Dict observations are concatenated key by key).

    :param observation_space: observation space (Box, Discrete, MultiDiscrete, MultiBinary or a Dict of those).
    :param action_space: action space (Box or Discrete).
    :param lr_schedule: unused (kept for SB3's policy signature).
    :param features_extractor_class: features extractor (default: flatten, or concatenate for Dict spaces).
    :param features_extractor_kwargs: keyword arguments of the features extractor.
    :param normalize_images: divide image observations by 255.
    :param zero_init: start with ``W = 0, b = 0`` (as ARS does); otherwise PyTorch's default init.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule | None = None,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        zero_init: bool = True,
    ):
        if not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise ValueError(f"LinearPolicy supports Box and Discrete action spaces, got {action_space}")
        if features_extractor_class is None:
            features_extractor_class = (
                CombinedExtractor if isinstance(observation_space, spaces.Dict) else FlattenExtractor
            )
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            squash_output=False,
        )
        self.zero_init = zero_init
        self.features_extractor = self.make_features_extractor()
        n_out = action_space.n if isinstance(action_space, spaces.Discrete) else int(np.prod(action_space.shape))
        self.action_net = nn.Linear(self.features_extractor.features_dim, int(n_out))
        if zero_init:
            nn.init.zeros_(self.action_net.weight)
            nn.init.zeros_(self.action_net.bias)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
            zero_init=self.zero_init,
        )
        return data

    def action_params(self, obs: PyTorchObs) -> th.Tensor:
        """The linear output ``W phi(s) + b`` (Box mean or Discrete logits), before clipping / argmax.

        :param obs: a batch of observations as tensors.
        :return: outputs ``(batch, n_out)``.
        """
        return self.action_net(self.extract_features(obs, self.features_extractor))

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        """Actions for a batch of observations (the policy is deterministic).

        :param obs: a batch of observations.
        :param deterministic: ignored: the actor is deterministic.
        :return: actions.
        """
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        out = self.action_params(observation)
        if isinstance(self.action_space, spaces.Discrete):
            return out.argmax(dim=1)
        return out.reshape((-1, *(self.action_space.shape or ())))
