"""GPOMDP (Baxter & Bartlett 2001) and the policy-gradient theorem (Sutton et al. 1999)."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_policysearch.common.episode_buffer import EpisodeSamples
from sb3_policysearch.common.gradient_estimators import gpomdp_gradient
from sb3_policysearch.common.natural_gradient import flat_grad
from sb3_policysearch.common.policy_gradient import LikelihoodRatioAlgorithm

__all__ = ["GPOMDP"]

BASELINES = ("none", "optimal", "value")


class GPOMDP(LikelihoodRatioAlgorithm):
    """GPOMDP: rewards weighted by the scores before them, ``grad J ~ 1/E sum_e sum_t (sum_{j<=t} grad log
    pi_j)(gamma^t r_t - b_t)`` with the time-dependent optimal baseline (:func:`~sb3_policysearch.common.
    gradient_estimators.gpomdp_gradient`); or, with ``baseline="value"``, its policy-gradient-theorem form ``1/E
    sum_t grad log pi_t gamma^t (G_t - V(s_t))`` with a learned critic (which also bootstraps episodes cut by
    ``n_steps``). Then one step of the policy's optimizer (Adam) along it.

    :param policy: ``"MlpPolicy"``, ``"LinearGaussianPolicy"``, ... or a class.
    :param env: env, VecEnv or env id.
    :param learning_rate: learning rate of the policy's optimizer (a number or an SB3 schedule of the remaining
        progress, logged as ``train/learning_rate``).
    :param n_episodes: complete episodes per update (None: ``n_steps`` per slot, only with ``baseline="value"``).
    :param max_episode_steps: the most steps one episode may take (default: the env's ``TimeLimit`` when every
        slot has one, else 100_000); a longer one raises :class:`~sb3_policysearch.common.episode_buffer.
        EndlessEpisodeError`.
    :param n_steps: steps per slot per rollout when ``n_episodes`` is None.
    :param gamma: discount.
    :param baseline: ``"none"``, ``"optimal"`` (time-dependent, per parameter) or ``"value"``.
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
        n_episodes: int | None = 10,
        max_episode_steps: int | None = None,
        n_steps: int = 2048,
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
        if n_episodes is None and baseline != "value":
            raise ValueError("GPOMDP without a critic needs complete episodes: pass n_episodes=... or baseline='value'")
        self.baseline = baseline
        self.n_critic_epochs, self.critic_batch_size = int(n_critic_epochs), int(critic_batch_size)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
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
        """GPOMDP's estimate of ``grad J`` from a rollout.

        :param samples: the rollout.
        :return: ``(P,)`` estimate, in the order of ``actor_params``.
        """
        if self.baseline == "value":
            log_prob = self._log_prob(samples.observations, samples.actions)
            weights = samples.discounts * (samples.returns - samples.old_values)
            return flat_grad((log_prob * weights.detach()).sum() / samples.n_segments, self.actor_params).double()
        self._require_complete_episodes(samples, f"GPOMDP with baseline={self.baseline!r}")
        scores = self._scores(samples)
        return gpomdp_gradient(
            scores,
            samples.segment,
            samples.timesteps,
            samples.rewards.double(),
            samples.discounts.double(),
            samples.n_segments,
            self.baseline,
        )
