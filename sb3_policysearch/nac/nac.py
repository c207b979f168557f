"""Natural actor-critic (Peters & Schaal 2008; Kakade 2002) with a KL-bounded step."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import FloatSchedule

from sb3_policysearch.common.episode_buffer import EpisodeSamples
from sb3_policysearch.common.gradient_estimators import segment_sums
from sb3_policysearch.common.natural_gradient import (
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    get_flat,
    natural_step_size,
    set_flat,
)
from sb3_policysearch.common.policy_gradient import PolicyGradientAlgorithm, check_step_size

__all__ = ["NAC"]

ESTIMATORS = ("fisher", "enac")


class NAC(PolicyGradientAlgorithm):
    """Natural actor-critic: the natural gradient ``F^-1 g`` with ``F`` the policy's Fisher (the Hessian of the mean
    ``KL(pi_old(.|s) || pi(.|s))``), stepped to the KL bound: ``theta += sqrt(2 epsilon / (w' F w)) w``.

    * ``estimator="fisher"``: ``g = grad mean[log pi(a|s) A]`` with GAE advantages from a learned critic, ``w =
      (F + damping I)^-1 g`` by conjugate gradient on Fisher-vector products (for neural policies);
    * ``estimator="enac"``: episodic NAC (Peters & Schaal 2008, Table 3): over complete episodes, regress the
      returns ``R_e = sum_t gamma^t r_t`` on ``[psi_e, 1]``, ``psi_e = sum_t grad log pi(a_t|s_t)``; the
      compatible weights are ``w = Cov(psi)^-1 Cov(psi, R)``, the natural gradient of the episode distribution
      (no critic; meant for linear policies, needs more episodes than parameters).

    :param policy: ``"MlpPolicy"``, ``"LinearGaussianPolicy"``, ... or a class.
    :param env: env, VecEnv or env id.
    :param learning_rate: learning rate of the critic (``"fisher"``; a number or an SB3 schedule of the remaining
        progress).
    :param epsilon: KL bound of each step (mean KL per state, second-order model): a number or an SB3 schedule of
        the remaining progress (evaluated at each update, logged as ``train/epsilon``).
    :param estimator: ``"fisher"`` or ``"enac"``.
    :param n_steps: steps per env slot per rollout (``"fisher"``).
    :param n_episodes: complete episodes per rollout (required by ``"enac"``).
    :param max_episode_steps: the most steps one episode may take (default: the env's ``TimeLimit`` when every
        slot has one, else 100_000); a longer one raises :class:`~sb3_policysearch.common.episode_buffer.
        EndlessEpisodeError`.
    :param gamma: discount.
    :param gae_lambda: GAE's ``lambda``.
    :param cg_max_steps: conjugate-gradient iterations.
    :param cg_damping: damping added to the Fisher.
    :param n_critic_updates: critic epochs per rollout.
    :param batch_size: critic minibatch size.
    :param normalize_advantage: standardise the advantages (``"fisher"``).
    :param enac_ridge: ridge on the eNAC regression.
    :param max_grad_norm: clip the critic's gradient norm (None: no clipping).
    :param use_sde: generalized state-dependent exploration.
    :param sde_sample_freq: gSDE resampling frequency.
    :param stats_window_size: episodes averaged in the logs.
    :param tensorboard_log: tensorboard folder.
    :param policy_kwargs: policy keyword arguments.
    :param verbose: verbosity.
    :param seed: seed.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    """

    schedulable = ("learning_rate", "epsilon")

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        epsilon: float | Schedule = 0.01,
        estimator: str = "fisher",
        n_steps: int = 2048,
        n_episodes: int | None = None,
        max_episode_steps: int | None = None,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        cg_max_steps: int = 15,
        cg_damping: float = 0.1,
        n_critic_updates: int = 10,
        batch_size: int = 128,
        normalize_advantage: bool = True,
        enac_ridge: float = 1e-6,
        max_grad_norm: float | None = None,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}: choose one of {ESTIMATORS}")
        if estimator == "enac" and n_episodes is None:
            raise ValueError("estimator='enac' regresses whole-episode returns: pass n_episodes=...")
        #: the KL bound as given (a number or a schedule); ``epsilon_schedule`` is rebuilt from it
        self.epsilon = check_step_size(epsilon, "epsilon")
        self.estimator = estimator
        self.cg_max_steps, self.cg_damping = int(cg_max_steps), float(cg_damping)
        self.n_critic_updates, self.batch_size = int(n_critic_updates), int(batch_size)
        self.normalize_advantage, self.enac_ridge = bool(normalize_advantage), float(enac_ridge)
        #: KL of the last update between the policies before and after it
        self.last_kl = 0.0
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            n_episodes=n_episodes,
            max_episode_steps=max_episode_steps,
            gamma=gamma,
            gae_lambda=gae_lambda,
            use_critic=estimator == "fisher",
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    def natural_direction(
        self, samples: EpisodeSamples, fisher: Callable[[th.Tensor], th.Tensor] | None = None
    ) -> tuple[th.Tensor, th.Tensor]:
        """The natural-gradient direction ``w`` and the vanilla gradient ``g`` it came from.

        :param samples: the rollout.
        :param fisher: the undamped Fisher-vector product at the current policy (built here when None).
        :return: ``(w, g)``, both ``(P,)`` in the order of ``actor_params`` (for eNAC, ``g`` is ``Cov(psi, R)``).
        """
        if self.estimator == "enac":
            self._require_complete_episodes(samples, "eNAC")
            scores = self._scores(samples)
            psi = segment_sums(scores, samples.segment, samples.n_segments)  # (E, P)
            returns = samples.segment_returns.double()
            centred_psi, centred_r = psi - psi.mean(0), returns - returns.mean()
            cov = centred_psi.T @ centred_psi / psi.shape[0]
            g = centred_psi.T @ centred_r / psi.shape[0]
            ridge = self.enac_ridge * (th.trace(cov) / cov.shape[0] + 1e-12)
            w = th.linalg.solve(cov + ridge * th.eye(cov.shape[0], dtype=cov.dtype), g)
            return w.float(), g.float()
        advantages = self._advantages(samples, self.normalize_advantage)
        log_prob = self._log_prob(samples.observations, samples.actions)
        g = flat_grad((log_prob * advantages).mean(), self.actor_params)
        if fisher is None:
            fisher = fisher_vector_product(self._frozen_kl(samples.observations), self.actor_params)
        undamped = fisher
        w = conjugate_gradient(lambda v: undamped(v) + self.cg_damping * v, g, self.cg_max_steps)
        return w, g

    def _setup_model(self) -> None:
        super()._setup_model()
        self.epsilon_schedule = FloatSchedule(self.epsilon)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "epsilon_schedule"]

    def train(self) -> None:
        """One natural-gradient step to the KL bound (and the critic's regression for ``"fisher"``)."""
        samples = self._begin_train()
        epsilon = self._scheduled(self.epsilon_schedule, "epsilon")
        mean_kl = self._frozen_kl(samples.observations)  # one frozen copy: Fisher products and the KL taken
        fvp = fisher_vector_product(mean_kl, self.actor_params)
        w, g = self.natural_direction(samples, fvp)
        if not bool(th.isfinite(w).all()):
            raise ValueError("the natural gradient is not finite: check the rewards' scale (or raise enac_ridge)")
        step = natural_step_size(w, fvp(w), epsilon) * w
        set_flat(self.actor_params, get_flat(self.actor_params) + step)
        with th.no_grad():
            kl = float(mean_kl())
        if self.use_critic:
            targets = samples.advantages + samples.old_values
            self.logger.record(
                "train/value_loss", self._fit_critic(samples, targets, self.n_critic_updates, self.batch_size)
            )
            with th.no_grad():  # a shared features extractor moves the policy in the critic's fit
                self.logger.record("train/kl_after_critic", float(mean_kl()))
        self._n_updates += 1
        self.last_kl = kl
        self.logger.record("train/kl", kl)
        self.logger.record("train/gradient_norm", float(g.norm()))
        self.logger.record("train/natural_gradient_norm", float(w.norm()))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
