"""A policy for goal-conditioned Dict observations: a linear gain on the goal error."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_policysearch.policies.actor_spec import ActorSpec

__all__ = ["GoalErrorPolicy"]


class GoalErrorPolicy(BasePolicy):
    """``a = clip(K (desired_goal - achieved_goal) + b)``: the lecture's "encode prior knowledge" as a compact
    parametrisation for goal-conditioned tasks (Gymnasium-Robotics Fetch and the like: Dict observations with
    ``achieved_goal`` and ``desired_goal``). For FetchReach, ``K`` is 4x3 and ``b`` 4: 16 parameters instead of
    the 68 of a linear policy on the full observation. With ``normalize_obs`` the two goals share their
    statistics, so the policy sees the goal error in units of the goals' spread (and ``K ~ 1`` is a good
    gain whatever the workspace's scale).

    :param observation_space: a Dict space with ``achieved_goal`` and ``desired_goal`` of one shape.
    :param action_space: a Box action space.
    :param lr_schedule: unused (SB3's policy signature).
    :param zero_init: start with ``K = 0, b = 0``.
    :param normalize_images: SB3's flag (goal vectors are no images; kept so that the policy rebuilds from its
        constructor parameters, as ``BasePolicy.load`` and remote workers rebuild it).
    """

    #: Dict keys that the observation normaliser must scale together
    shared_normalization: tuple[tuple[str, ...], ...] = (("achieved_goal", "desired_goal"),)
    #: observation keys the policy reads itself: a contextual search on one of them needs no context-dependent
    #: mean (the engine's ``context_features="auto"``)
    context_inputs: tuple[str, ...] = ("achieved_goal", "desired_goal")

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule | None = None,
        zero_init: bool = True,
        normalize_images: bool = True,
    ):
        if not isinstance(observation_space, spaces.Dict) or not {"achieved_goal", "desired_goal"} <= set(
            observation_space.spaces
        ):
            raise ValueError(
                f"GoalErrorPolicy needs a Dict observation space with 'achieved_goal' and 'desired_goal', got "
                f"{observation_space}: use 'LinearPolicy' or 'MultiInputPolicy' for other spaces"
            )
        achieved, desired = observation_space.spaces["achieved_goal"], observation_space.spaces["desired_goal"]
        if achieved.shape != desired.shape:
            raise ValueError(f"achieved_goal {achieved.shape} and desired_goal {desired.shape} differ in shape")
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"GoalErrorPolicy needs a Box action space, got {action_space}")
        super().__init__(observation_space, action_space, normalize_images=normalize_images, squash_output=False)
        self.zero_init = zero_init
        goal_dim = int(np.prod(desired.shape or (1,)))
        self.action_net = nn.Linear(goal_dim, int(np.prod(action_space.shape or (1,))))
        if zero_init:
            nn.init.zeros_(self.action_net.weight)
            nn.init.zeros_(self.action_net.bias)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(zero_init=self.zero_init)
        return data

    @staticmethod
    def goal_error(obs: PyTorchObs) -> th.Tensor:
        """``desired_goal - achieved_goal``, flattened.

        :param obs: a batch of Dict observations as tensors.
        :return: ``(batch, goal_dim)``.
        """
        assert isinstance(obs, dict)
        err = obs["desired_goal"].float() - obs["achieved_goal"].float()
        return err.reshape(err.shape[0], -1)

    def action_params(self, obs: PyTorchObs) -> th.Tensor:
        """``K e + b`` before clipping.

        :param obs: a batch of observations.
        :return: ``(batch, action_dim)``.
        """
        return self.action_net(self.goal_error(obs))

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        """Actions for a batch of observations (deterministic).

        :param obs: a batch of observations.
        :param deterministic: ignored.
        :return: actions.
        """
        return self._predict(obs, deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self.action_params(observation).reshape((-1, *(self.action_space.shape or ())))

    def episodic_actor(self) -> Any:
        """The actor for episodic search: ``action_net`` on the goal error (with a numpy fast path).

        :return: an :class:`~sb3_policysearch.policies.actor_spec.ActorSpec`.
        """

        def numpy_features(obs: Any) -> np.ndarray:
            err = np.asarray(obs["desired_goal"], dtype=np.float32) - np.asarray(obs["achieved_goal"], dtype=np.float32)
            return err.reshape(err.shape[0], -1)

        return ActorSpec(
            modules=[self.action_net],
            forward=lambda p, obs: p.action_params(obs),
            chain=[self.action_net],
            numpy_features=numpy_features,
        )
