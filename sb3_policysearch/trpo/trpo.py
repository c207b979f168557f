"""TRPO (Schulman, Levine, Moritz, Jordan & Abbeel 2015) on the episode-aware rollout."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import FloatSchedule, explained_variance

from sb3_policysearch.common.natural_gradient import (
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
    kl_line_search,
    natural_step_size,
)
from sb3_policysearch.common.policy_gradient import PolicyGradientAlgorithm, check_step_size

__all__ = ["TRPO"]


class TRPO(PolicyGradientAlgorithm):
    """Trust region policy optimisation.

    Per rollout (Schulman et al. 2015, eq. 14 and Appendix C): with GAE advantages ``A`` (Schulman et al. 2016),

    ``max_theta L(theta) = mean[pi_theta(a|s) / pi_old(a|s) A]  s.t.  mean KL(pi_old(.|s) || pi_theta(.|s)) <= delta``,

    solved by the natural-gradient step ``d = sqrt(2 delta / (x' F x)) x``, ``x = F^-1 g`` by conjugate gradient on
    Fisher-vector products (``g = grad L``), then a backtracking line search that accepts the first ``beta^k d``
    whose exact mean KL is at most ``target_kl`` and whose surrogate improves. The critic is regressed on GAE's
    ``lambda``-returns ``A + V_old``. The actor's parameters are those the action distribution depends on and the
    value does not (:func:`~sb3_policysearch.common.policy_gradient.actor_parameters`), so custom policies work;
    the KL sums over the action dimensions.

    :param policy: ``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``, ``"LinearGaussianPolicy"`` or a class.
    :param env: env, VecEnv or env id.
    :param learning_rate: learning rate of the critic (a number or an SB3 schedule of the remaining progress).
    :param n_steps: steps per env slot per rollout.
    :param batch_size: critic minibatch size.
    :param gamma: discount.
    :param gae_lambda: GAE's ``lambda``.
    :param cg_max_steps: conjugate-gradient iterations.
    :param cg_damping: damping added to the Fisher.
    :param line_search_shrinking_factor: ``beta`` of the backtracking.
    :param line_search_max_iter: backtracking steps after the full one.
    :param n_critic_updates: critic epochs per rollout.
    :param normalize_advantage: standardise the advantages.
    :param target_kl: the trust region ``delta`` (mean KL per state): a number or an SB3 schedule of the remaining
        progress (evaluated at each update, logged as ``train/target_kl``).
    :param sub_sampling_factor: Fisher-vector products on every ``k``-th sample only (cheaper).
    :param n_episodes: collect complete episodes instead of ``n_steps`` per slot.
    :param max_episode_steps: the most steps one episode may take (default: the env's ``TimeLimit`` when every
        slot has one, else 100_000); a longer one raises :class:`~sb3_policysearch.common.episode_buffer.
        EndlessEpisodeError`.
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

    schedulable = ("learning_rate", "target_kl")

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        n_steps: int = 2048,
        batch_size: int = 128,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        cg_max_steps: int = 15,
        cg_damping: float = 0.1,
        line_search_shrinking_factor: float = 0.8,
        line_search_max_iter: int = 10,
        n_critic_updates: int = 10,
        normalize_advantage: bool = True,
        target_kl: float | Schedule = 0.01,
        sub_sampling_factor: int = 1,
        n_episodes: int | None = None,
        max_episode_steps: int | None = None,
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
        target_kl = check_step_size(target_kl, "target_kl")
        if int(sub_sampling_factor) < 1 or int(batch_size) < 1:
            raise ValueError("sub_sampling_factor and batch_size must be >= 1")
        self.batch_size = int(batch_size)
        self.cg_max_steps, self.cg_damping = int(cg_max_steps), float(cg_damping)
        self.line_search_shrinking_factor = float(line_search_shrinking_factor)
        self.line_search_max_iter = int(line_search_max_iter)
        self.n_critic_updates = int(n_critic_updates)
        self.normalize_advantage = bool(normalize_advantage)
        #: the trust region as given (a number or a schedule); ``target_kl_schedule`` is rebuilt from it
        self.target_kl = target_kl
        self.sub_sampling_factor = int(sub_sampling_factor)
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            n_episodes=n_episodes,
            max_episode_steps=max_episode_steps,
            gamma=gamma,
            gae_lambda=gae_lambda,
            use_critic=True,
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

    def _setup_model(self) -> None:
        super()._setup_model()
        self.target_kl_schedule = FloatSchedule(self.target_kl)

    def train(self) -> None:
        """One TRPO update from the collected rollout (see the class docstring)."""
        samples = self._begin_train()
        target_kl = self._scheduled(self.target_kl_schedule, "target_kl")
        obs, actions = samples.observations, samples.actions
        advantages = self._advantages(samples, self.normalize_advantage)
        params = self.actor_params
        with th.no_grad():
            old_log_prob = self._log_prob(obs, actions)
        mean_kl = self._frozen_kl(obs)
        if self.sub_sampling_factor == 1:
            kl_for_fisher = mean_kl
        else:
            sub = slice(None, None, self.sub_sampling_factor)
            kl_for_fisher = self._frozen_kl({k: v[sub] for k, v in obs.items()} if isinstance(obs, dict) else obs[sub])

        def surrogate() -> th.Tensor:
            log_prob = self._log_prob(obs, actions)
            return (th.exp(log_prob - old_log_prob) * advantages).mean()

        surrogate_old = surrogate()
        g = flat_grad(surrogate_old, params)
        fvp = fisher_vector_product(kl_for_fisher, params, self.cg_damping)
        direction = conjugate_gradient(fvp, g, self.cg_max_steps)
        full_step = natural_step_size(direction, fvp(direction), target_kl) * direction
        baseline = float(surrogate_old.detach())

        def evaluate() -> tuple[float, float]:
            with th.no_grad():
                return float(surrogate()) - baseline, float(mean_kl())

        result = kl_line_search(
            params,
            full_step,
            evaluate,
            target_kl,
            expected_improvement=float(g @ full_step),
            backtrack_coef=self.line_search_shrinking_factor,
            max_backtracks=self.line_search_max_iter,
        )
        targets = samples.advantages + samples.old_values  # GAE's lambda-returns
        value_loss = self._fit_critic(samples, targets, self.n_critic_updates, self.batch_size)
        with th.no_grad():  # a shared features extractor moves the policy in the critic's fit
            self.logger.record("train/kl_after_critic", float(mean_kl()))
        self._n_updates += 1
        with th.no_grad():
            values = self.policy.predict_values(obs).flatten()
        self.logger.record("train/kl", result.kl if result.accepted else 0.0)
        self.logger.record("train/surrogate_improvement", result.improvement if result.accepted else 0.0)
        self.logger.record("train/is_line_search_success", float(result.accepted))
        self.logger.record("train/line_search_fraction", result.fraction)
        self.logger.record("train/value_loss", value_loss)
        explained = explained_variance(values.cpu().numpy(), targets.cpu().numpy())
        self.logger.record("train/explained_variance", float(explained))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", float(th.exp(self.policy.log_std.detach()).mean()))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.last_line_search = result

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "last_line_search", "target_kl_schedule"]
