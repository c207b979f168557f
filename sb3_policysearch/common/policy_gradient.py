"""The base of the action-based policy gradients: SB3's ``OnPolicyAlgorithm`` with an episode-aware rollout.

Rollouts are ``n_steps`` per env slot (as PPO), or, with ``n_episodes``, complete episodes: every slot is reset
at the start of the rollout, and the rollout ends once ``n_episodes`` episodes have finished (a slot that has
played its share idles; its steps are not stored and not counted in ``num_timesteps``). Each sample keeps its time
step; terminations and truncations are told apart (:class:`~sb3_policysearch.common.episode_buffer.
EpisodeRolloutBuffer`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import (
    ActorCriticCnnPolicy,
    ActorCriticPolicy,
    BasePolicy,
    MultiInputActorCriticPolicy,
)
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv

from sb3_policysearch.common.checkpoint import save_with_state
from sb3_policysearch.common.episode_buffer import (
    EpisodeRolloutBuffer,
    EpisodeSamples,
    check_observations,
    check_rewards,
    endless_episode_error,
    resolve_episode_step_cap,
)
from sb3_policysearch.common.gradient_estimators import per_sample_scores
from sb3_policysearch.policies.linear_gaussian import LinearGaussianPolicy

__all__ = [
    "LikelihoodRatioAlgorithm",
    "PolicyGradientAlgorithm",
    "actor_parameters",
    "check_step_size",
    "distribution_kl",
]

SelfPolicyGradientAlgorithm = TypeVar("SelfPolicyGradientAlgorithm", bound="PolicyGradientAlgorithm")


def check_step_size(value: float | Schedule, name: str) -> float | Schedule:
    """A step-size-like hyperparameter as given: a positive number (as a float) or an SB3 schedule (a callable of
    the remaining progress, checked at each update by :meth:`PolicyGradientAlgorithm._scheduled`).

    :param value: the number or schedule.
    :param name: the hyperparameter, for the messages.
    :return: ``float(value)`` for a number, else the schedule.
    """
    if callable(value):
        return value
    if isinstance(value, bool) or not isinstance(value, int | float | np.number):
        raise TypeError(
            f"{name} must be a positive number or a schedule (a callable of progress_remaining, e.g. SB3's "
            f"LinearSchedule), got {type(value).__name__}"
        )
    if not float(value) > 0:
        raise ValueError(f"{name} must be positive, got {value}")
    return float(value)


def actor_parameters(policy: BasePolicy, exclude_shared: bool = True) -> list[th.nn.Parameter]:
    """The parameters that shape the action distribution and not the value: the actor that a natural-gradient
    or trust-region step moves.

    A policy may name them itself with an ``actor_parameters()`` method. Otherwise they are found from the
    computation graph, not from parameter names: the parameters the action distribution depends on, less those
    the value depends on too (a shared features extractor is left to the critic's loss), so custom policies work.

    :param policy: an SB3 actor-critic policy.
    :param exclude_shared: leave the parameters the value depends on too to the critic (False for algorithms
        without a critic, whose actor must train a shared features extractor itself).
    :return: the actor's parameters, in ``policy.parameters()`` order.
    """
    named = getattr(policy, "actor_parameters", None)
    if callable(named):
        return list(named())
    if not isinstance(policy, ActorCriticPolicy):
        raise TypeError(
            f"{type(policy).__name__} is not an ActorCriticPolicy and has no actor_parameters(): cannot tell its "
            "actor from its critic"
        )
    params = [p for p in policy.parameters() if p.requires_grad]
    space = policy.observation_space
    sampled = [space.sample() for _ in range(2)]
    obs: np.ndarray | dict[str, np.ndarray]
    if isinstance(space, spaces.Dict):
        obs = {k: np.stack([x[k] for x in sampled]) for k in space.spaces}
    else:
        obs = np.stack(sampled)
    obs_t, _ = policy.obs_to_tensor(obs)
    dist = policy.get_distribution(obs_t)
    action_out = _distribution_tensors(dist)
    used = th.autograd.grad(th.stack([t.sum() for t in action_out]).sum(), params, allow_unused=True)
    value_used = th.autograd.grad(policy.predict_values(obs_t).sum(), params, allow_unused=True)
    pairs = zip(params, used, value_used, strict=True)
    return [p for p, a, v in pairs if a is not None and (v is None or not exclude_shared)]


def _distribution_tensors(dist: Distribution) -> list[th.Tensor]:
    """The tensors that parametrise an SB3 distribution (mean and std, or logits)."""
    inner = dist.distribution
    dists = inner if isinstance(inner, list) else [inner]
    out: list[th.Tensor] = []
    for d in dists:
        if isinstance(d, th.distributions.Normal):
            out += [d.loc, d.scale]
        elif isinstance(d, th.distributions.Categorical | th.distributions.Bernoulli):
            out.append(d.logits)
        else:
            raise TypeError(f"unsupported action distribution {type(d).__name__}")
    return out


def distribution_kl(old: Distribution, new: Distribution) -> th.Tensor:
    """``KL(old || new)`` per sample, summed over the action dimensions (SB3's ``kl_divergence`` keeps them
    apart for diagonal Gaussians). SB3 policies reuse one distribution object: pass a ``copy.copy`` of the old one.

    :param old: the frozen old action distribution.
    :param new: the current one.
    :return: ``(n,)`` KLs.
    """
    if old is new:
        raise ValueError("old and new are the same distribution object: keep a copy.copy() of the old one")
    old_d, new_d = old.distribution, new.distribution
    if isinstance(old_d, list) and isinstance(new_d, list):  # MultiCategorical
        kl = th.stack([th.distributions.kl_divergence(p, q) for p, q in zip(old_d, new_d, strict=True)], dim=1)
    elif not isinstance(old_d, list) and not isinstance(new_d, list):
        kl = th.distributions.kl_divergence(old_d, new_d)
    else:
        raise TypeError("the two distributions are of different kinds")
    return kl.sum(dim=1) if kl.dim() > 1 else kl


class PolicyGradientAlgorithm(OnPolicyAlgorithm):
    """Base class of REINFORCE, GPOMDP, NAC and TRPO (see the module docstring for the rollouts).

    :param policy: ``"MlpPolicy"``, ``"CnnPolicy"``, ``"MultiInputPolicy"``, ``"LinearGaussianPolicy"`` or a class.
    :param env: env, VecEnv or env id.
    :param learning_rate: learning rate (schedule) of the algorithm's optimizer.
    :param n_steps: steps per env slot per rollout (ignored with ``n_episodes``).
    :param n_episodes: collect this many complete episodes per rollout instead.
    :param gamma: discount.
    :param gae_lambda: GAE's ``lambda``.
    :param use_critic: whether a value function is fitted (and used to bootstrap truncated episodes).
    :param ent_coef: entropy coefficient (where the algorithm uses one).
    :param vf_coef: value-loss coefficient (where the algorithm uses one).
    :param max_grad_norm: gradient clipping of the optimizer steps (None: none).
    :param use_sde: generalized state-dependent exploration.
    :param sde_sample_freq: resample the gSDE noise every this many steps (-1: per rollout).
    :param stats_window_size: episodes averaged for the rollout logs.
    :param tensorboard_log: tensorboard folder.
    :param policy_kwargs: policy keyword arguments.
    :param verbose: verbosity.
    :param seed: seed.
    :param device: torch device.
    :param _init_setup_model: build the model at construction.
    :param max_episode_steps: with ``n_episodes``, the most steps one episode may take before training stops
        with an :class:`~sb3_policysearch.common.episode_buffer.EndlessEpisodeError` (None: the env's
        ``TimeLimit``, ``spec.max_episode_steps``, when every slot has one, else 100_000).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": ActorCriticPolicy,
        "CnnPolicy": ActorCriticCnnPolicy,
        "MultiInputPolicy": MultiInputActorCriticPolicy,
        "LinearGaussianPolicy": LinearGaussianPolicy,
    }
    #: the step-size-like hyperparameters that take an SB3 schedule (each evaluated at every update and logged as
    #: ``train/<name>``; ``learning_rate`` through SB3's ``lr_schedule``, the others through ``<name>_schedule``)
    schedulable: ClassVar[tuple[str, ...]] = ("learning_rate",)
    policy: ActorCriticPolicy
    rollout_buffer: EpisodeRolloutBuffer  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule,
        n_steps: int = 2048,
        n_episodes: int | None = None,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        use_critic: bool = True,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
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
        max_episode_steps: int | None = None,
    ):
        if max_episode_steps is not None and int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1 (or None for the default), got {max_episode_steps}")
        if n_episodes is not None and int(n_episodes) < 1:
            raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
        if n_episodes is None and int(n_steps) < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps}")
        self.n_episodes = None if n_episodes is None else int(n_episodes)
        #: with ``n_episodes``, the most steps one episode may take before it is an error (None: the default)
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.use_critic = bool(use_critic)
        self._episode_timesteps: np.ndarray | None = None
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=int(n_steps),
            gamma=gamma,
            gae_lambda=gae_lambda,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=float("inf") if max_grad_norm is None else float(max_grad_norm),
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
            supported_action_spaces=(spaces.Box, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary),
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.rollout_buffer = EpisodeRolloutBuffer(
            self.observation_space, self.action_space, self.n_envs, self.gamma, self.gae_lambda, self.device
        )
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, use_sde=self.use_sde, **self.policy_kwargs
        )
        self.policy = self.policy.to(self.device)
        self._split_parameters()

    def _split_parameters(self) -> None:
        """The actor's parameters (moved by the policy-gradient step) and the critic's (by the value loss); a shared
        features extractor is the critic's when there is one, else the actor's."""
        self.actor_params = actor_parameters(self.policy, exclude_shared=self.use_critic)
        actor_ids = {id(p) for p in self.actor_params}
        self.critic_params = [p for p in self.policy.parameters() if id(p) not in actor_ids]

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "actor_params", "critic_params"]

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """Save as an SB3 zip, plus the same state pickle-free (:func:`sb3_policysearch.hub.load_checkpoint`
        reads it).

        :param path: file path or buffer.
        :param exclude: attribute names not to save.
        :param include: attribute names to save in addition.
        """
        save_with_state(self, path, exclude=exclude, include=include)

    def set_parameters(self, *args: Any, **kwargs: Any) -> None:
        """SB3's ``set_parameters``; the actor/critic split is recomputed afterwards.

        :param args: see ``BaseAlgorithm.set_parameters``.
        :param kwargs: see ``BaseAlgorithm.set_parameters``.
        """
        super().set_parameters(*args, **kwargs)
        self._split_parameters()

    def learn(
        self: SelfPolicyGradientAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str = "",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfPolicyGradientAlgorithm:
        """SB3's on-policy ``learn``: collect a rollout, then :meth:`train`, until ``total_timesteps`` are counted.

        :param total_timesteps: env steps to count (the last rollout is completed).
        :param callback: SB3 callback(s).
        :param log_interval: dump the logs every this many rollouts.
        :param tb_log_name: tensorboard run name (default: the class name, e.g. ``TRPO_1``).
        :param reset_num_timesteps: start counting from 0 (False: continue, e.g. after ``load``).
        :param progress_bar: show a progress bar.
        :return: the model.
        """
        if self.env is None:
            name = type(self).__name__
            raise ValueError(
                f"this {name} model has no environment to learn from (it was loaded without one): call "
                f"model.set_env(env) first, or load it with {name}.load(path, env=env)"
            )
        return super().learn(
            total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name or type(self).__name__,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        out = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if self._episode_timesteps is None or bool(np.all(np.asarray(self._last_episode_starts))):
            self._episode_timesteps = np.zeros(self.n_envs, dtype=np.int64)
        return out

    def collect_rollouts(self, env: VecEnv, callback: BaseCallback, rollout_buffer: Any, n_rollout_steps: int) -> bool:
        """Fill the episode buffer: ``n_rollout_steps`` per slot, or ``n_episodes`` complete episodes.

        :param env: the training VecEnv.
        :param callback: called once per VecEnv step (``on_step``) and at the rollout's start and end.
        :param rollout_buffer: the :class:`EpisodeRolloutBuffer`.
        :param n_rollout_steps: steps per slot (ignored with ``n_episodes``).
        :return: False when a callback stopped training.
        """
        assert isinstance(rollout_buffer, EpisodeRolloutBuffer)
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        n_envs = env.num_envs
        episodic = self.n_episodes is not None
        if episodic or self._episode_timesteps is None:
            self._episode_timesteps = np.zeros(n_envs, dtype=np.int64)
        if episodic:  # complete episodes: every slot starts one now
            self._last_obs = env.reset()  # type: ignore[assignment]
            self._last_episode_starts = np.ones(n_envs, dtype=bool)
            n_wanted = int(self.n_episodes)  # type: ignore[arg-type]
            active = np.arange(n_envs) < n_wanted
            n_started = int(active.sum())
            step_cap = resolve_episode_step_cap(env, self.max_episode_steps)
        else:
            active = np.ones(n_envs, dtype=bool)
        unchanged = "Nothing was learned from this rollout: the policy is as it was before it"
        check_observations(self._last_obs, note=unchanged)  # type: ignore[arg-type]
        if self.use_sde:
            self.policy.reset_noise(n_envs)
        callback.on_rollout_start()
        zero_values = np.zeros(n_envs)
        n_steps = 0
        new_obs: Any = self._last_obs
        while active.any() if episodic else n_steps < n_rollout_steps:
            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                self.policy.reset_noise(n_envs)
            actions, values, log_probs = self._rollout_step(self._last_obs)
            clipped_actions = actions  # the names of SB3's collect_rollouts, for callbacks reading locals
            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)
            new_obs, rewards, dones, infos = env.step(clipped_actions)
            check_observations(new_obs, note=unchanged)
            check_rewards(rewards, note=unchanged)
            all_active = not episodic or bool(active.all())
            self.num_timesteps += n_envs if all_active else int(active.sum())
            callback.update_locals(locals())
            if not callback.on_step():
                return False
            # a dead agent's padded slot (ParameterSharingVecEnv: infos[i]["active"] False) is no sample, and the end
            # of its padding no episode (a plain VecMonitor logs one)
            live = np.fromiter((info.get("active", True) for info in infos), dtype=bool, count=n_envs)
            counted = active if live.all() else active & live
            if all_active and counted is active:
                self._update_info_buffer(infos, dones)
            else:
                idx = np.flatnonzero(counted)
                self._update_info_buffer([infos[i] for i in idx], dones[idx])
            truncated = np.zeros(n_envs, dtype=bool)
            any_done = bool(dones.any())
            if any_done:
                for i in np.flatnonzero(dones):
                    truncated[i] = bool(infos[i].get("TimeLimit.truncated", False))
            terminated = dones & ~truncated
            bootstrap = np.zeros(n_envs)
            if self.use_critic and any_done and truncated.any():
                for i in np.flatnonzero(truncated & counted):
                    terminal = infos[i].get("terminal_observation")
                    if terminal is not None:
                        batch = (
                            {k: np.asarray(v)[None] for k, v in terminal.items()}
                            if isinstance(terminal, dict)
                            else np.asarray(terminal)[None]
                        )
                        check_observations(batch, slots=[int(i)], note=unchanged)
                        terminal_obs = self.policy.obs_to_tensor(terminal)[0]
                        with th.no_grad():
                            bootstrap[i] = float(self.policy.predict_values(terminal_obs)[0])
            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1)
            rollout_buffer.add(
                self._last_obs,  # type: ignore[arg-type]
                actions,
                rewards,
                values.reshape(-1) if self.use_critic else zero_values,
                log_probs.reshape(-1),
                self._episode_timesteps,
                counted,
                dones,
                terminated,
                bootstrap,
            )
            self._episode_timesteps = np.where(dones, 0, self._episode_timesteps + 1)
            if episodic and any_done:
                for i in np.flatnonzero(dones & counted):  # (a padding segment's end is no episode)
                    if n_started < n_wanted:
                        n_started += 1  # the slot's next episode counts too
                    else:
                        active[i] = False
            self._last_obs = new_obs
            self._last_episode_starts = dones
            n_steps += 1
            if episodic and int(self._episode_timesteps.max()) >= step_cap:
                endless = np.flatnonzero(active & (self._episode_timesteps >= step_cap))
                if endless.size:
                    slot = int(endless[0])
                    steps = int(self._episode_timesteps[slot])
                    raise endless_episode_error(slot, steps, step_cap, self.max_episode_steps)
        last_values = None
        if self.use_critic and not episodic:
            with th.no_grad():
                last_values = self.policy.predict_values(obs_as_tensor(new_obs, self.device)).cpu().numpy().ravel()
        rollout_buffer.finish(last_values)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True

    def _rollout_step(self, obs: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The actions of one VecEnv step of the rollout, with the critic's values and the actions'
        log-probabilities (an algorithm whose policy is not an SB3 actor-critic, MOTO's time-indexed one,
        overrides this).

        :param obs: the slots' observations.
        :return: ``(actions, values, log_probs)`` as numpy arrays (actions unclipped, as SB3 stores them).
        """
        with th.no_grad():
            actions_t, values_t, log_probs_t = self.policy(obs_as_tensor(obs, self.device))
        return actions_t.cpu().numpy(), values_t.cpu().numpy(), log_probs_t.cpu().numpy()

    # ------------------------------------------------------------------ shared pieces of the updates
    def _fit_critic(self, samples: EpisodeSamples, targets: th.Tensor, n_epochs: int, batch_size: int | None) -> float:
        """Regress ``V`` on the targets (minibatch steps of the policy's optimizer; the actor's parameters get no
        gradient from this loss).

        :param samples: the rollout.
        :param targets: per-sample regression targets (rewards-to-go, or GAE's ``lambda``-returns).
        :param n_epochs: passes over the data.
        :param batch_size: minibatch size (None: full batch).
        :return: the mean squared error of the last pass.
        """
        losses: list[float] = []
        for _ in range(n_epochs):
            losses = []
            for idx in samples.minibatches(batch_size):
                batch = samples.select(idx)
                values = self.policy.predict_values(batch["observations"]).flatten()
                loss = th.nn.functional.mse_loss(values, targets[idx])
                self.policy.optimizer.zero_grad()
                loss.backward()
                if np.isfinite(self.max_grad_norm):
                    th.nn.utils.clip_grad_norm_(self.critic_params, self.max_grad_norm)
                self.policy.optimizer.step()
                losses.append(float(loss.item()))
        return float(np.mean(losses)) if losses else float("nan")

    def _apply_actor_gradient(self, gradient: th.Tensor) -> None:
        """One ascent step of the policy's optimizer along an estimate of ``grad J`` (the critic untouched).

        :param gradient: ``(P,)`` estimate, in the order of ``actor_params``.
        """
        if not bool(th.isfinite(gradient).all()):
            raise ValueError("the policy-gradient estimate is not finite: check the rewards' scale and the policy")
        self.policy.optimizer.zero_grad()
        offset = 0
        for p in self.actor_params:
            p.grad = -gradient[offset : offset + p.numel()].view_as(p).to(p.dtype).clone()
            offset += p.numel()
        if np.isfinite(self.max_grad_norm):
            th.nn.utils.clip_grad_norm_(self.actor_params, self.max_grad_norm)
        self.policy.optimizer.step()
        self.policy.optimizer.zero_grad()

    def _require_complete_episodes(self, samples: EpisodeSamples, what: str) -> None:
        """Clear error when an estimator needs whole episodes and the rollout cut some.

        :param samples: the rollout.
        :param what: the estimator, for the message.
        """
        if not bool(samples.segment_complete.all()):
            raise ValueError(
                f"{what} needs complete episodes, but the rollout holds episodes cut by n_steps: pass "
                "n_episodes=... (or use baseline='value', which bootstraps the cut episodes with the critic)"
            )

    def _frozen_kl(self, obs: Any) -> Callable[[], th.Tensor]:
        """``() -> mean KL(pi_now(.|s) || pi(.|s))`` over ``obs``, with ``pi_now`` the policy as it is at this call
        (SB3 policies reuse one distribution object, so a copy of it is kept) and ``pi`` the policy at each later
        call: the trust region's constraint, its Fisher-vector products and the KL a step actually took.

        :param obs: observations (a tensor or a dict of them).
        :return: the KL function (differentiable in the current parameters).
        """
        with th.no_grad():
            old = copy.copy(self.policy.get_distribution(obs))
        return lambda: distribution_kl(old, self.policy.get_distribution(obs)).mean()

    def _action_for_log_prob(self, actions: th.Tensor) -> th.Tensor:
        """Actions in the shape the SB3 distribution's ``log_prob`` expects: flat indices for Discrete, else one
        row per sample (a multi-dimensional Box action flattened, as SB3's rollout buffer stores it).

        :param actions: stored actions ``(n, ...)``.
        :return: actions for ``log_prob``.
        """
        if isinstance(self.action_space, spaces.Discrete):
            return actions.long().flatten()
        return actions.reshape(actions.shape[0], -1)

    def _log_prob(self, obs: Any, actions: th.Tensor) -> th.Tensor:
        """``log pi(a_i | s_i)`` of a batch under the current policy (differentiable in its parameters).

        :param obs: observations (a tensor or a dict of them).
        :param actions: the actions taken, as stored.
        :return: ``(n,)`` log-probabilities (summed over the action dimensions).
        """
        return self.policy.get_distribution(obs).log_prob(self._action_for_log_prob(actions))

    def _scores(self, samples: EpisodeSamples) -> th.Tensor:
        """The per-sample scores ``grad log pi(a_t | s_t)`` of the rollout with respect to ``actor_params``
        (:func:`~sb3_policysearch.common.gradient_estimators.per_sample_scores`), in float64 for the estimators.

        :param samples: the rollout.
        :return: ``(n, P)`` scores.
        """
        return per_sample_scores(
            self.policy,
            self.actor_params,
            samples.observations,
            samples.actions,
            discrete=isinstance(self.action_space, spaces.Discrete),
        ).double()

    @staticmethod
    def _advantages(samples: EpisodeSamples, normalize: bool) -> th.Tensor:
        """GAE's advantages of the rollout, standardised ``(A - mean A) / (std A + 1e-8)`` when asked (and there is
        more than one sample).

        :param samples: the rollout.
        :param normalize: standardise.
        :return: ``(n,)`` advantages.
        """
        advantages = samples.advantages
        if normalize and advantages.numel() > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        return advantages

    def _scheduled(self, schedule: Schedule, name: str) -> float:
        """A step-size-like hyperparameter at this update: ``schedule(progress_remaining)`` (SB3's convention, 1 at the
        start of ``learn`` and 0 at its end), checked and logged as ``train/<name>``. A schedule may reach 0 (a linear
        one ending at 0 gives 0 at the last update, whose step then is 0), not go below it.

        :param schedule: the hyperparameter's schedule (``FloatSchedule`` of the number or callable given).
        :param name: the hyperparameter.
        :return: its value.
        """
        value = schedule(self._current_progress_remaining)
        if not (np.isfinite(value) and value >= 0):
            raise ValueError(
                f"the schedule of {name} gave {value} at progress_remaining={self._current_progress_remaining:.4g}: "
                f"it must stay a finite number >= 0 over the whole run (check the schedule's end value and sign)"
            )
        self.logger.record(f"train/{name}", value)
        return value

    def _begin_train(self) -> EpisodeSamples:
        """The collected rollout, checked; the policy in training mode and the learning rate updated.

        :return: the rollout's samples.
        """
        samples = self.rollout_buffer.result
        if samples is None:
            raise RuntimeError("collect a rollout before train()")
        self._check_samples(samples)
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        return samples

    def _check_samples(self, samples: EpisodeSamples) -> None:
        """Clear errors for NaN rewards or an empty rollout.

        :param samples: the rollout.
        """
        if samples.n_samples == 0:
            raise ValueError("the rollout holds no samples")
        if not bool(th.isfinite(samples.rewards).all()):
            raise ValueError("the rollout's rewards contain NaN or inf: check the environment (or VecNormalize)")


class LikelihoodRatioAlgorithm(PolicyGradientAlgorithm):
    """Vanilla likelihood-ratio gradients (REINFORCE, GPOMDP): one optimizer step along :meth:`gradient_estimate`
    per rollout, and the critic's regression on the rewards-to-go when the baseline is a value function.
    Subclasses set ``n_critic_epochs`` and ``critic_batch_size``.
    """

    n_critic_epochs: int
    critic_batch_size: int

    def gradient_estimate(self, samples: EpisodeSamples) -> th.Tensor:
        """The estimate of ``grad J`` from a rollout.

        :param samples: the rollout.
        :return: ``(P,)`` estimate, in the order of ``actor_params``.
        """
        raise NotImplementedError

    def train(self) -> None:
        """One ascent step along the gradient estimate (and the critic's regression with a value baseline)."""
        samples = self._begin_train()
        gradient = self.gradient_estimate(samples).detach()
        self._apply_actor_gradient(gradient.float())
        if self.use_critic:
            loss = self._fit_critic(samples, samples.returns, self.n_critic_epochs, self.critic_batch_size)
            self.logger.record("train/value_loss", loss)
        self._n_updates += 1
        self.logger.record("train/gradient_norm", float(gradient.norm()))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
