"""An episode-aware rollout buffer for the action-based policy gradients.

SB3's ``RolloutBuffer`` bootstraps at every rollout end and folds a truncation's bootstrap value into the reward;
it keeps no time index. The estimators of the lecture need more: the time step ``t`` of every sample (for the
discount ``gamma^t`` of the policy-gradient theorem and GPOMDP's time-dependent baselines), rewards-to-go and
whole-episode returns, and the difference between an episode that *terminated* (no future: never bootstrap) and
one that was *truncated* (by a time limit, or by the end of the rollout: bootstrap with the critic when there is
one).

The buffer is filled one VecEnv step at a time on a ``(T, n_envs)`` grid, with a mask for the env slots that
count (with ``n_episodes`` rollouts, a slot that has played its share idles until the others finish). A
*segment* is the samples of one slot between two episode boundaries within the rollout; :meth:`finish` flattens
the grid segment by segment and computes, per sample:

* ``returns``: the discounted reward-to-go ``G_t = sum_{k >= t} gamma^(k-t) r_k (+ gamma^(T-t) V(s_T))``, the
  bootstrap only at a truncation or a rollout cut and only with values given;
* ``advantages``: GAE(``lambda``) (Schulman et al. 2016), ``delta_t = r_t + gamma V(s_{t+1}) - V(s_t)``, with
  ``V(s_{t+1}) = 0`` after a termination;
* ``discounts``: ``gamma^t`` with ``t`` the time step within the episode (carried across rollouts);

and per segment its discounted return ``sum_t gamma^t r_t`` and whether it is a complete episode (started at
``t = 0``, ended by the environment).

The checks of what an environment hands an algorithm live here too, shared by the episodic engine and the
action-based rollouts: :func:`check_observations` and :func:`check_rewards` (one ``np.isfinite`` over the batch
per step, a clear :class:`NonFiniteEnvDataError` naming the slot and entries otherwise), and the episode step cap
(:func:`resolve_episode_step_cap`, :class:`EndlessEpisodeError`) for envs whose episodes never end.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "DEFAULT_MAX_EPISODE_STEPS",
    "EndlessEpisodeError",
    "EpisodeRolloutBuffer",
    "EpisodeSamples",
    "NonFiniteEnvDataError",
    "check_observations",
    "check_rewards",
    "endless_episode_error",
    "env_time_limit",
    "resolve_episode_step_cap",
]

#: the episode step cap when neither the caller nor the env's ``TimeLimit`` (``spec.max_episode_steps``) gives one
DEFAULT_MAX_EPISODE_STEPS = 100_000


class NonFiniteEnvDataError(ValueError):
    """The environment returned a NaN or infinite observation or reward."""


class EndlessEpisodeError(ValueError, RuntimeError):
    """An episode ran past the episode step cap without ending (a ``RuntimeError`` too, as it was before)."""


def _bad_entries(batch: np.ndarray, row: int) -> str:
    """``entries [i, j] = [nan, inf]`` for the non-finite entries of one row (at most 5 named)."""
    values = np.asarray(batch[row]).reshape(-1)
    bad = np.flatnonzero(~np.isfinite(values))
    shown = bad[:5]
    more = f" and {bad.size - shown.size} more" if bad.size > shown.size else ""
    return f"entries {shown.tolist()}{more} = {values[shown].tolist()}"


def check_observations(
    obs: np.ndarray | dict[str, np.ndarray], slots: Sequence[int] | None = None, note: str = ""
) -> None:
    """Refuse NaN or infinite observations (one ``np.isfinite`` per floating-point array on the happy path;
    integer and boolean observations are skipped).

    :param obs: a batch of observations, one row per VecEnv slot (a dict of batches for Dict spaces).
    :param slots: the slot of each row (default ``0 .. n - 1``).
    :param note: appended to the message (what the caller kept unchanged, e.g.).
    :raises NonFiniteEnvDataError: naming the slot, the Dict key and the offending entries, and the fix.
    """
    items = obs.items() if isinstance(obs, dict) else ((None, obs),)
    for key, value in items:
        arr = np.asarray(value)
        if arr.dtype.kind not in "fc" or bool(np.isfinite(arr).all()):
            continue
        batch = arr.reshape(arr.shape[0], -1) if arr.ndim > 1 else arr.reshape(-1, 1)
        row = int(np.flatnonzero(~np.isfinite(batch).all(axis=1))[0])
        slot = row if slots is None else int(slots[row])
        where = "" if key is None else f"[{key!r}]"
        raise NonFiniteEnvDataError(
            f"the env returned a non-finite observation{where} in VecEnv slot {slot}: {_bad_entries(batch, row)}. "
            "Fix the environment (a NaN usually comes from a simulation that blew up or a division by zero), or "
            "end the episode there; to find the step, wrap the VecEnv in VecCheckNan(venv, raise_exception=True)"
            + (f". {note}" if note else "")
        )


def check_rewards(rewards: np.ndarray, note: str = "") -> None:
    """Refuse NaN or infinite rewards (one ``np.isfinite`` on the happy path).

    :param rewards: the rewards of one VecEnv step ``(n_envs,)``.
    :param note: appended to the message.
    :raises NonFiniteEnvDataError: naming the slots and values, and the fix.
    """
    arr = np.asarray(rewards)
    if bool(np.isfinite(arr).all()):
        return
    flat = arr.reshape(-1)
    bad = np.flatnonzero(~np.isfinite(flat))
    raise NonFiniteEnvDataError(
        f"the env returned NaN or infinite rewards in VecEnv slots {bad[:10].tolist()}: {flat[bad[:5]].tolist()}. Fix "
        "the reward, or clip it (e.g. gymnasium.wrappers.TransformReward(env, lambda r: float(np.clip(r, lo, hi))))"
        + (f". {note}" if note else "")
    )


def resolve_episode_step_cap(env: VecEnv | None, max_episode_steps: int | None) -> int:
    """The most steps an episode may take before :class:`EndlessEpisodeError`.

    :param env: the training VecEnv (its slots' ``spec.max_episode_steps``, the ``TimeLimit`` of ``gym.make``,
        give the default).
    :param max_episode_steps: the caller's cap (None: the largest ``TimeLimit`` of the env's slots when every slot
        has one, else :data:`DEFAULT_MAX_EPISODE_STEPS`).
    :return: the cap.
    :raises ValueError: for a cap below 1.
    """
    if max_episode_steps is not None:
        if int(max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps must be >= 1 (or None for the default), got {max_episode_steps}")
        return int(max_episode_steps)
    limit = env_time_limit(env)
    return DEFAULT_MAX_EPISODE_STEPS if limit is None else limit


def env_time_limit(env: VecEnv | None) -> int | None:
    """The largest time limit of a VecEnv's slots: their ``TimeLimit`` (``spec.max_episode_steps``, set by
    ``gym.make``), else the ``time_limit`` attribute of envs that truncate themselves (the package's robosuite
    and via-point envs).

    :param env: the VecEnv, or None.
    :return: the limit, or None when some slot has none (or there is no env).
    """
    if env is None:
        return None
    try:
        specs = env.get_attr("spec")
    except AttributeError:  # envs without a spec (PettingZoo copies): no limit known
        return None
    limits = [getattr(spec, "max_episode_steps", None) for spec in specs]
    if env.has_attr("time_limit"):  # the shorter of the two ends the episodes
        own = env.get_attr("time_limit")
        limits = [
            mine if limit is None else limit if mine is None else min(limit, mine)
            for limit, mine in zip(limits, own, strict=True)
        ]
    known = [int(limit) for limit in limits if isinstance(limit, int) and limit >= 1]
    if not known or len(known) < len(limits):
        return None
    return max(known)


def endless_episode_error(slot: int, steps: int, cap: int, max_episode_steps: int | None) -> EndlessEpisodeError:
    """The error for an episode that has run ``steps >= cap`` steps without ending.

    :param slot: the VecEnv slot.
    :param steps: the steps its episode has taken.
    :param cap: the cap in force.
    :param max_episode_steps: the caller's setting (None: the default, from the env's ``TimeLimit`` or
        :data:`DEFAULT_MAX_EPISODE_STEPS`).
    :return: the exception, to raise.
    """
    source = "" if max_episode_steps is not None else " (the default: the env's TimeLimit, else 100_000)"
    return EndlessEpisodeError(
        f"the episode in VecEnv slot {slot} has run {steps} steps without ending, the cap max_episode_steps={cap}"
        f"{source}: the env never ends its episodes. Wrap it in a time limit (gym.make(..., max_episode_steps=N) "
        "or gymnasium.wrappers.TimeLimit(env, N)), or pass max_episode_steps=... when its episodes are that long"
    )


@dataclass
class EpisodeSamples:
    """A finished rollout, flattened segment by segment (torch tensors on the buffer's device).

    :param observations: ``(n, *obs_shape)`` (a dict of them for Dict spaces).
    :param actions: ``(n, *action_shape)`` (``(n,)`` for Discrete).
    :param old_log_prob: log-probabilities under the policy that acted.
    :param old_values: critic values ``V(s_t)`` at acting time (zeros without a critic).
    :param rewards: rewards ``r_t``.
    :param returns: rewards-to-go ``G_t`` (bootstrapped at truncations when values were given).
    :param advantages: GAE advantages.
    :param timesteps: time step within the episode.
    :param discounts: ``gamma^t``.
    :param segment: index of each sample's segment (``0 .. n_segments - 1``, samples of a segment contiguous and in
        time order).
    :param segment_returns: per segment, ``sum_t gamma^t r_t`` over its samples (+ the discounted bootstrap).
    :param segment_complete: per segment, started at ``t = 0`` and ended by termination or truncation.
    :param segment_terminated: per segment, ended by a termination.
    """

    observations: th.Tensor | dict[str, th.Tensor]
    actions: th.Tensor
    old_log_prob: th.Tensor
    old_values: th.Tensor
    rewards: th.Tensor
    returns: th.Tensor
    advantages: th.Tensor
    timesteps: th.Tensor
    discounts: th.Tensor
    segment: th.Tensor
    segment_returns: th.Tensor
    segment_complete: th.Tensor
    segment_terminated: th.Tensor

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.rewards.shape[0])

    @property
    def segment_starts(self) -> th.Tensor:
        """Boolean mask of each segment's first sample."""
        first = th.ones_like(self.segment, dtype=th.bool)
        first[1:] = self.segment[1:] != self.segment[:-1]
        return first

    @property
    def n_segments(self) -> int:
        """Number of segments."""
        return int(self.segment_returns.shape[0])

    def select(self, idx: th.Tensor) -> dict[str, Any]:
        """The per-sample fields at ``idx`` (for minibatches).

        :param idx: sample indices.
        :return: dict of ``observations``, ``actions``, ``old_log_prob``, ``old_values``, ``returns``,
            ``advantages``.
        """
        obs = (
            {k: v[idx] for k, v in self.observations.items()}
            if isinstance(self.observations, dict)
            else self.observations[idx]
        )
        return {
            "observations": obs,
            "actions": self.actions[idx],
            "old_log_prob": self.old_log_prob[idx],
            "old_values": self.old_values[idx],
            "returns": self.returns[idx],
            "advantages": self.advantages[idx],
        }

    def minibatches(self, batch_size: int | None, generator: th.Generator | None = None) -> Iterator[th.Tensor]:
        """Shuffled index batches covering every sample once.

        :param batch_size: samples per batch (None: one batch of all).
        :param generator: torch generator for the permutation.
        :return: iterator of index tensors.
        """
        n = self.n_samples
        perm = th.randperm(n, generator=generator, device="cpu").to(self.rewards.device)
        size = n if batch_size is None else int(batch_size)
        for start in range(0, n, size):
            yield perm[start : start + size]


class EpisodeRolloutBuffer:
    """Rollout storage with time indices, episode segments and termination/truncation kept apart.

    :param observation_space: observation space.
    :param action_space: action space.
    :param n_envs: VecEnv slots.
    :param gamma: discount.
    :param gae_lambda: GAE's ``lambda``.
    :param device: torch device of :meth:`samples`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        n_envs: int,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        device: th.device | str = "cpu",
    ):
        if not 0.0 <= gamma <= 1.0 or not 0.0 <= gae_lambda <= 1.0:
            raise ValueError(f"gamma and gae_lambda must lie in [0, 1], got {gamma} and {gae_lambda}")
        self.observation_space, self.action_space = observation_space, action_space
        self.n_envs, self.gamma, self.gae_lambda = int(n_envs), float(gamma), float(gae_lambda)
        self.device = th.device(device)
        self.reset()

    def reset(self) -> None:
        """Empty the buffer."""
        self._obs: list[Any] = []
        self._actions: list[np.ndarray] = []
        self._rewards: list[np.ndarray] = []
        self._values: list[np.ndarray] = []
        self._log_probs: list[np.ndarray] = []
        self._timesteps: list[np.ndarray] = []
        self._active: list[np.ndarray] = []
        self._ends: list[np.ndarray] = []
        self._terminated: list[np.ndarray] = []
        self._bootstrap: list[np.ndarray] = []
        self.result: EpisodeSamples | None = None

    def add(
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        actions: np.ndarray,
        rewards: np.ndarray,
        values: np.ndarray,
        log_probs: np.ndarray,
        timesteps: np.ndarray,
        active: np.ndarray,
        ends: np.ndarray,
        terminated: np.ndarray,
        bootstrap: np.ndarray,
    ) -> None:
        """Store one VecEnv step of every slot.

        :param obs: observations the actions were taken in ``(n_envs, ...)``.
        :param actions: actions ``(n_envs, ...)``.
        :param rewards: rewards ``(n_envs,)``.
        :param values: critic values of ``obs`` ``(n_envs,)`` (zeros without a critic).
        :param log_probs: log-probabilities of the actions ``(n_envs,)``.
        :param timesteps: time step within the episode of each slot ``(n_envs,)``.
        :param active: which slots' samples count.
        :param ends: which slots' episodes ended with this step.
        :param terminated: which ended by termination (the rest of ``ends`` were truncated).
        :param bootstrap: value of the next state where a truncated episode is to be bootstrapped (else 0).
        """
        if isinstance(obs, dict):
            self._obs.append({k: np.array(v, copy=True) for k, v in obs.items()})
        else:
            self._obs.append(np.array(obs, copy=True))
        self._actions.append(np.array(actions, copy=True))
        for store, value, dtype in (
            (self._rewards, rewards, np.float64),
            (self._values, values, np.float64),
            (self._log_probs, log_probs, np.float64),
            (self._timesteps, timesteps, np.int64),
            (self._active, active, bool),
            (self._ends, ends, bool),
            (self._terminated, terminated, bool),
            (self._bootstrap, bootstrap, np.float64),
        ):
            arr = np.array(value, dtype=dtype).reshape(-1)  # a copy
            if arr.shape[0] != self.n_envs:
                raise ValueError(f"expected one entry per env slot ({self.n_envs}), got shape {np.shape(value)}")
            store.append(arr)

    def finish(self, last_values: np.ndarray | None = None) -> EpisodeSamples:
        """Close the open segments and compute returns, advantages and segment statistics.

        :param last_values: ``V`` of each slot's next observation, to bootstrap segments the rollout cut
            (None: no bootstrap, e.g. without a critic).
        :return: the flattened samples (also kept as ``self.result``).
        """
        if not self._rewards:
            raise ValueError("the buffer is empty: collect at least one step before finish()")
        rewards, values = np.stack(self._rewards), np.stack(self._values)
        env_ends = np.stack(self._ends)  # ended by the environment (termination or truncation)
        active, ends = np.stack(self._active), env_ends.copy()
        terminated, bootstrap = np.stack(self._terminated), np.stack(self._bootstrap).copy()
        timesteps = np.stack(self._timesteps)
        n_steps, n_envs = rewards.shape
        # a slot's last counted sample closes its segment; an open one is cut by the rollout (bootstrap if given)
        for env in range(n_envs):
            rows = np.flatnonzero(active[:, env])
            if rows.size and not ends[rows[-1], env]:
                ends[rows[-1], env] = True
                bootstrap[rows[-1], env] = 0.0 if last_values is None else float(np.asarray(last_values)[env])
        cut = ends & ~terminated  # truncated by the env or by the rollout: bootstrap (0 without values)
        next_value = np.where(terminated & ends, 0.0, np.where(cut, bootstrap, 0.0))
        returns = np.zeros_like(rewards)
        advantages = np.zeros_like(rewards)
        g = np.zeros(n_envs)
        a = np.zeros(n_envs)
        for t in reversed(range(n_steps)):
            following_value = values[t + 1] if t + 1 < n_steps else np.zeros(n_envs)
            g = rewards[t] + self.gamma * np.where(ends[t], next_value[t], g)
            v_next = np.where(ends[t], next_value[t], following_value)
            delta = rewards[t] + self.gamma * v_next - values[t]
            a = delta + self.gamma * self.gae_lambda * np.where(ends[t], 0.0, a)
            returns[t], advantages[t] = g, a

        # flatten slot by slot: the samples of a segment contiguous and in time order
        order_t, order_env = [], []
        for env in range(n_envs):
            rows = np.flatnonzero(active[:, env])
            order_t.append(rows)
            order_env.append(np.full(rows.shape[0], env))
        ts, es = np.concatenate(order_t), np.concatenate(order_env)
        seg_end = ends[ts, es]
        segment = np.concatenate([[0], np.cumsum(seg_end[:-1])]).astype(np.int64)
        n_segments = int(segment[-1]) + 1
        time_index = timesteps[ts, es]
        discounts = self.gamma ** time_index.astype(np.float64)
        first = np.flatnonzero(np.concatenate([[True], segment[1:] != segment[:-1]]))
        last = np.flatnonzero(seg_end)
        segment_returns = discounts[first] * returns[ts[first], es[first]]
        segment_terminated = terminated[ts[last], es[last]]
        segment_complete = (time_index[first] == 0) & env_ends[ts[last], es[last]]
        assert segment_returns.shape[0] == n_segments

        def tensor(x: np.ndarray, dtype: th.dtype | None = th.float32) -> th.Tensor:
            return th.as_tensor(x, dtype=dtype, device=self.device)

        if isinstance(self._obs[0], dict):
            obs: th.Tensor | dict[str, th.Tensor] = {
                k: tensor(np.stack([o[k] for o in self._obs])[ts, es], None) for k in self._obs[0]
            }
        else:
            obs = tensor(np.stack(self._obs)[ts, es], None)
        actions = np.stack(self._actions)[ts, es]
        action_dtype = th.long if isinstance(self.action_space, spaces.Discrete | spaces.MultiDiscrete) else th.float32
        self.result = EpisodeSamples(
            observations=obs,
            actions=tensor(actions, action_dtype),
            old_log_prob=tensor(np.stack(self._log_probs)[ts, es]),
            old_values=tensor(values[ts, es]),
            rewards=tensor(rewards[ts, es]),
            returns=tensor(returns[ts, es]),
            advantages=tensor(advantages[ts, es]),
            timesteps=tensor(time_index, th.long),
            discounts=tensor(discounts),
            segment=tensor(segment, th.long),
            segment_returns=tensor(segment_returns),
            segment_complete=tensor(segment_complete, th.bool),
            segment_terminated=tensor(segment_terminated, th.bool),
        )
        return self.result
