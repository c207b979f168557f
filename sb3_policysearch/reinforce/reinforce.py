"""REINFORCE (Williams 1992) with the lecture's baselines."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch.common.episode_buffer import EpisodeSamples
from sb3_policysearch.common.gradient_estimators import reinforce_gradient
from sb3_policysearch.common.policy_gradient import LikelihoodRatioAlgorithm

__all__ = ["REINFORCE"]

BASELINES = ("none", "mean", "optimal", "value")


class REINFORCE(LikelihoodRatioAlgorithm):
    """REINFORCE: ``grad J ~ 1/E sum_e (sum_t grad log pi(a_t|s_t)) (R_e - b)`` over complete episodes, ``R_e =
    sum_t gamma^t r_t`` (:func:`~sb3_policysearch.common.gradient_estimators.reinforce_gradient`), then one step of
    the policy's optimizer (Adam) along it.

    :param policy: ``"MlpPolicy"``, ``"LinearGaussianPolicy"``, ... or a class.
    :param env: env, VecEnv or env id.
    :param learning_rate: learning rate of the policy's optimizer (a number or an SB3 schedule of the remaining
        progress, logged as ``train/learning_rate``).
    :param n_episodes: complete episodes per update.
    :param max_episode_steps: the most steps one episode may take (default: the env's ``TimeLimit`` when every
        slot has one, else 100_000); a longer one raises :class:`~sb3_policysearch.common.episode_buffer.
        EndlessEpisodeError`.
    :param gamma: discount.
    :param baseline: ``"none"``, ``"mean"`` (average return), ``"optimal"`` (per-parameter minimum-variance
        baseline, Peters & Schaal 2008) or ``"value"`` (a learned ``V(s_0)``).
    :param n_critic_epochs: critic epochs per update (``baseline="value"``).
    :param critic_batch_size: critic minibatch size.
    :param max_grad_norm: clip the gradient norm (None: no clipping).
    :param stats_window_size: episodes averaged in the logs.
    :param tensorboard_log: tensorboard folder.
    :param policy_kwargs: policy keyword arguments.
    :param verbose: verbosity.
    :param seed: seed.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    """

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-3,
        n_episodes: int = 10,
        max_episode_steps: int | None = None,
        gamma: float = 0.99,
        baseline: str = "optimal",
        n_critic_epochs: int = 5,
        critic_batch_size: int = 64,
        max_grad_norm: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if baseline not in BASELINES:
            raise ValueError(f"unknown baseline {baseline!r}: choose one of {BASELINES}")
        self.baseline = baseline
        self.n_critic_epochs, self.critic_batch_size = int(n_critic_epochs), int(critic_batch_size)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_episodes=n_episodes,
            max_episode_steps=max_episode_steps,
            gamma=gamma,
            gae_lambda=1.0,
            use_critic=baseline == "value",
            max_grad_norm=max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def gradient_estimate(self, samples: EpisodeSamples) -> th.Tensor:
        """REINFORCE's estimate of ``grad J`` from a rollout of complete episodes.

        :param samples: the rollout.
        :return: ``(P,)`` estimate, in the order of ``actor_params``.
        """
        self._require_complete_episodes(samples, "REINFORCE")
        scores = self._scores(samples)
        baseline: str | th.Tensor = self.baseline
        if self.baseline == "value":
            baseline = samples.old_values[samples.segment_starts].double()  # V(s_0) of each episode
        return reinforce_gradient(scores, samples.segment, samples.segment_returns.double(), baseline)
