"""Parameter sharing: PettingZoo ``ParallelEnv`` copies as one SB3 ``VecEnv``, one slot per agent.

Every agent of every copy is a VecEnv slot, so one SB3 policy acts for all agents (Gupta et al. 2017's parameter
sharing) and any SB3 algorithm trains it. Unlike SuperSuit's wrapper:

- ``seed`` works: ``venv.seed(s)`` seeds copy ``c``'s next reset with ``s + c`` (SB3's convention, per copy);
- truncation is kept apart from termination: a time limit sets ``infos[i]["TimeLimit.truncated"]`` and
  ``terminal_observation``, so algorithms bootstrap it;
- agent death: an agent that is done while its copy plays on reports ``done`` once, then *pads* its slot (zero
  observation, zero reward, ``infos[i]["active"] = False``, its actions ignored) until the copy resets; the
  padding segment ends with ``done`` (truncated) at that reset, so no reward of a live episode is ever credited
  to padding steps. The package's action-based algorithms leave padded steps out of their batch, and
  :class:`ActiveVecMonitor` out of the episode statistics;
- episodic search plays one candidate per copy (:meth:`reset_copy`, :meth:`step_copies`).

What a copy returns is checked against what it declared: an agent outside ``possible_agents`` (which would get
no slot, and keep its copy from ever resetting) and an observation of the wrong shape raise a ``ValueError``
naming the agent, the copy and the expected and actual shapes.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecMonitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

__all__ = ["ActiveVecMonitor", "ParameterSharingVecEnv"]


class ParameterSharingVecEnv(VecEnv):
    """``n_envs`` copies of a PettingZoo ``ParallelEnv`` whose agents share one policy.

    :param env_fn: builds one ``ParallelEnv`` (e.g. ``lambda: simple_spread_v4.parallel_env(continuous_actions=True)``).
    :param n_envs: number of copies; ``num_envs = n_envs * len(possible_agents)``, ordered copy by copy, agents in
        ``possible_agents`` order.
    :raises ValueError: when agents have different observation or action spaces (share a policy only between
        agents that see and act alike: pad or split them first).
    """

    def __init__(self, env_fn: Callable[[], Any], n_envs: int = 1):
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.envs = [env_fn() for _ in range(n_envs)]
        first = self.envs[0]
        self.agents: list[str] = list(first.possible_agents)
        if not self.agents:
            raise ValueError("the env has no agents (possible_agents is empty)")
        obs_space = first.observation_space(self.agents[0])
        act_space = first.action_space(self.agents[0])
        for agent in self.agents[1:]:
            if first.observation_space(agent) != obs_space or first.action_space(agent) != act_space:
                raise ValueError(
                    f"agent {agent!r} has spaces {first.observation_space(agent)} / {first.action_space(agent)}, "
                    f"{self.agents[0]!r} {obs_space} / {act_space}: parameter sharing needs the same spaces for "
                    "every agent"
                )
        if not isinstance(obs_space, spaces.Box):
            raise ValueError(f"unsupported observation space {obs_space}: parameter sharing supports Box observations")
        self.n_agents = len(self.agents)
        self._agent_set = frozenset(self.agents)
        super().__init__(n_envs * self.n_agents, obs_space, act_space)
        self._obs = np.zeros((self.num_envs, *obs_space.shape), dtype=obs_space.dtype)
        self._active = np.zeros(self.num_envs, dtype=bool)
        self._actions: np.ndarray | None = None
        #: which copies ended their episode (and were reset) in the last step
        self.copies_ended = np.zeros(n_envs, dtype=bool)
        self.render_mode = getattr(first, "render_mode", None)

    # ------------------------------------------------------------------ helpers
    def _slot(self, copy: int, agent_index: int) -> int:
        return copy * self.n_agents + agent_index

    def _check_agents(self, copy: int, agents: Any, what: str) -> None:
        """Refuse agents that ``possible_agents`` does not list (they have no slot).

        :param copy: the copy.
        :param agents: the agent names the copy returned (keys of a dict, or ``env.agents``).
        :param what: where they came from, for the message.
        :raises ValueError: naming the unknown agents.
        """
        unknown = [a for a in agents if a not in self._agent_set]
        if unknown:
            raise ValueError(
                f"copy {copy} returned {what} for the agents {unknown}, which are not in its possible_agents "
                f"{self.agents}: every agent needs a slot, fixed at construction. List every agent that can ever "
                "appear in possible_agents"
            )

    def _set_obs(self, copy: int, slot: int, agent: str, value: Any) -> None:
        """Store one agent's observation, checking its shape.

        :param copy: the copy.
        :param slot: the agent's slot.
        :param agent: the agent.
        :param value: its observation.
        :raises ValueError: when the shape is not the observation space's.
        """
        arr = np.asarray(value)
        expected = self._obs.shape[1:]
        # only unit axes may differ (a scalar for shape (1,)): anything else would be broadcast into garbage
        if arr.shape != expected and tuple(d for d in arr.shape if d != 1) != tuple(d for d in expected if d != 1):
            raise ValueError(
                f"copy {copy} returned an observation of shape {arr.shape} for agent {agent!r}, but its "
                f"observation_space is {self.observation_space} (shape {expected}): fix the env, or "
                "declare the space its observations have"
            )
        self._obs[slot] = arr.reshape(expected)

    def _reset_copy(self, copy: int, seed: int | None, options: dict | None) -> None:
        obs, infos = self.envs[copy].reset(seed=seed, options=options)
        if not obs.keys() <= self._agent_set:
            self._check_agents(copy, obs, "observations at reset")
        for k, agent in enumerate(self.agents):
            slot = self._slot(copy, k)
            self._active[slot] = agent in obs
            if agent in obs:
                self._set_obs(copy, slot, agent, obs[agent])
            else:
                self._obs[slot] = 0
            self.reset_infos[slot] = dict(infos.get(agent, {}))

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> VecEnvObs:
        """Reset every copy (with the seeds and options set by ``seed`` / ``set_options``, then cleared).

        :return: observations ``(num_envs, *obs_shape)``.
        """
        for copy in range(len(self.envs)):
            slot = self._slot(copy, 0)
            self._reset_copy(copy, self._seeds[slot], self._options[slot] or None)
        self._reset_seeds()
        self._reset_options()
        return self._obs.copy()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next reset: copy ``c`` with ``seed + c`` (every slot of a copy shares its seed).

        :param seed: the seed (None: unseeded).
        :return: the seed of each slot.
        """
        if seed is None:
            seed = int(np.random.default_rng().integers(0, 2**31 - 1))
        self._seeds = [seed + copy for copy in range(len(self.envs)) for _ in range(self.n_agents)]
        return self._seeds

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions of every slot (those of inactive slots are ignored).

        :param actions: ``(num_envs, *action_shape)``.
        """
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every copy with its live agents' actions; a copy whose agents are all done is reset.

        :return: observations, rewards, dones, infos (SB3's conventions).
        """
        assert self._actions is not None, "step_async first"
        return self._step(range(len(self.envs)))

    def step_copies(self, actions: np.ndarray, copies: Sequence[int]) -> VecEnvStepReturn:
        """Step only some copies (the others neither step nor change): for callers that play whole copies, such as
        episodic search with one candidate per copy, whose finished copies must not play on.

        :param actions: ``(num_envs, *action_shape)`` (only the rows of the copies' slots are read).
        :param copies: the copies to step.
        :return: observations, rewards, dones and infos of every slot; the other copies' slots keep their
            observations, with reward 0, not done and an empty info.
        """
        chosen = [int(c) for c in copies]
        if len(set(chosen)) != len(chosen) or not all(0 <= c < len(self.envs) for c in chosen):
            raise ValueError(f"copies must be distinct copies in [0, {len(self.envs)}), got {list(copies)[:10]}")
        actions = np.asarray(actions)
        if actions.shape[:1] != (self.num_envs,):
            raise ValueError(f"actions need one row per slot ({self.num_envs}), got shape {actions.shape}")
        self._actions = actions
        return self._step(chosen)

    def reset_copy(self, copy: int, seed: int | None = None, options: dict | None = None) -> np.ndarray:
        """Reset one copy.

        :param copy: the copy.
        :param seed: its reset seed.
        :param options: its reset options.
        :return: the observations of its slots ``(n_agents, *obs_shape)`` (also in the VecEnv's next step).
        """
        slots = self.copy_slots(copy)
        self._reset_copy(copy, seed, options)
        return self._obs[slots.start : slots.stop].copy()

    @property
    def active_slots(self) -> np.ndarray:
        """Which slots hold a live agent now (the others pad) ``(num_envs,)``, a copy."""
        return self._active.copy()

    def copy_slots(self, copy: int) -> range:
        """The VecEnv slots of a copy's agents.

        :param copy: the copy.
        :return: its slots.
        :raises ValueError: for a copy that does not exist.
        """
        if not 0 <= int(copy) < len(self.envs):
            raise ValueError(f"there is no copy {copy}: the copies are 0 to {len(self.envs) - 1}")
        return range(self._slot(copy, 0), self._slot(copy + 1, 0))

    def _step(self, copies: Any) -> VecEnvStepReturn:
        assert self._actions is not None
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        self.copies_ended = np.zeros(len(self.envs), dtype=bool)
        for copy in copies:
            self._step_copy(copy, rewards, dones, infos)
        return self._obs.copy(), rewards, dones, infos

    def _step_copy(self, copy: int, rewards: np.ndarray, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """Step one copy, writing its slots' rows of the outputs (``copies_ended[copy]`` when it was reset).

        :param copy: the copy.
        :param rewards: the step's rewards, all slots.
        :param dones: the step's dones, all slots.
        :param infos: the step's infos, all slots.
        """
        assert self._actions is not None
        env = self.envs[copy]
        live = {
            agent: self._actions[self._slot(copy, k)]
            for k, agent in enumerate(self.agents)
            if self._active[self._slot(copy, k)]
        }
        obs, rew, term, trunc, info = env.step(live)
        if not obs.keys() <= self._agent_set:
            self._check_agents(copy, obs, "observations")
        if not set(env.agents) <= self._agent_set:
            self._check_agents(copy, env.agents, "env.agents")
        for k, agent in enumerate(self.agents):
            slot = self._slot(copy, k)
            if agent not in live:  # padding: the agent was done earlier
                infos[slot]["active"] = False
                self._obs[slot] = 0
                continue
            rewards[slot] = rew.get(agent, 0.0)
            infos[slot] = dict(info.get(agent, {}))
            infos[slot]["active"] = True
            ended_t, ended_tr = bool(term.get(agent, False)), bool(trunc.get(agent, False))
            if agent in obs:
                self._set_obs(copy, slot, agent, obs[agent])
            elif not (ended_t or ended_tr):
                raise ValueError(f"the env returned no observation for the live agent {agent!r}")
            if ended_t or ended_tr:
                dones[slot] = True
                infos[slot]["TimeLimit.truncated"] = ended_tr and not ended_t
                infos[slot]["terminal_observation"] = self._obs[slot].copy()
                self._active[slot] = False
                self._obs[slot] = 0
        if not env.agents:  # the copy's episode is over: close the open segments, then reset
            for k in range(self.n_agents):
                slot = self._slot(copy, k)
                if not dones[slot]:  # padding, or an agent the env removed without a flag: truncated here
                    dones[slot] = True
                    infos[slot]["TimeLimit.truncated"] = True
                    infos[slot]["terminal_observation"] = self._obs[slot].copy()
            self.copies_ended[copy] = True
            self._reset_copy(copy, None, None)
            return
        for k, agent in enumerate(self.agents):  # an agent that joins mid-episode starts a segment of its own
            slot = self._slot(copy, k)
            if agent in env.agents and not self._active[slot] and not dones[slot] and agent in obs:
                dones[slot] = True
                infos[slot].update({"TimeLimit.truncated": True, "terminal_observation": self._obs[slot].copy()})
                self._active[slot] = True
                self._set_obs(copy, slot, agent, obs[agent])

    def close(self) -> None:
        """Close every copy."""
        for env in self.envs:
            env.close()

    def _copies(self, indices: VecEnvIndices) -> list[int]:
        slots = self._get_indices(indices)
        return [slot // self.n_agents for slot in slots]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """An attribute of the copy of each slot.

        :param attr_name: the attribute.
        :param indices: slots (default: all).
        :return: one value per slot.
        """
        return [getattr(self.envs[c], attr_name) for c in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute on the copies of the slots.

        :param attr_name: the attribute.
        :param value: its value.
        :param indices: slots (default: all).
        """
        for c in sorted(set(self._copies(indices))):
            setattr(self.envs[c], attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list:
        """Call a method of the copies of the slots (once per copy).

        :param method_name: the method.
        :param method_args: its positional arguments.
        :param indices: slots (default: all).
        :param method_kwargs: its keyword arguments.
        :return: one result per slot.
        """
        copies = self._copies(indices)
        results = {c: getattr(self.envs[c], method_name)(*method_args, **method_kwargs) for c in dict.fromkeys(copies)}
        return [results[c] for c in copies]  # once per copy, the result repeated for each of its slots

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """PettingZoo envs are not Gymnasium-wrapped.

        :param wrapper_class: the wrapper.
        :param indices: slots.
        :return: False per slot.
        """
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One rendered frame per copy (``render_mode="rgb_array"``).

        :return: the frames.
        """
        return [env.render() for env in self.envs]


class ActiveVecMonitor(VecMonitor):
    """SB3's ``VecMonitor`` for :class:`ParameterSharingVecEnv`: episode statistics of the live agents only.

    A plain ``VecMonitor`` counts every slot's steps and logs each ``done`` as an episode, so a dead agent's padding
    (``infos[i]["active"] == False``) shows up as episodes of return 0, and the padding steps lengthen nothing but
    still count. This one counts only live steps and logs no episode for a padding segment; everything else
    (``info["episode"]``, ``filename``, ``info_keywords``) is ``VecMonitor``'s.

    :param venv: the VecEnv (a :class:`ParameterSharingVecEnv`, possibly wrapped).
    :param filename: as ``VecMonitor``'s.
    :param info_keywords: as ``VecMonitor``'s.
    """

    def __init__(self, venv: VecEnv, filename: str | None = None, info_keywords: tuple[str, ...] = ()):
        super().__init__(venv, filename=filename, info_keywords=info_keywords)

    def step_wait(self) -> VecEnvStepReturn:
        """Step, counting the live agents' steps; add ``info["episode"]`` where a live agent's episode ended.

        :return: observations, rewards, dones, infos.
        """
        obs, rewards, dones, infos = self.venv.step_wait()
        live = np.fromiter((info.get("active", True) for info in infos), dtype=bool, count=len(infos))
        self.episode_returns += np.where(live, rewards, 0.0).astype(np.float32)
        self.episode_lengths += live
        new_infos = list(infos)
        for i in np.flatnonzero(dones):
            if live[i]:
                info = dict(infos[i])
                episode_info = {
                    "r": self.episode_returns[i],
                    "l": self.episode_lengths[i],
                    "t": round(time.time() - self.t_start, 6),
                }
                for key in self.info_keywords:
                    episode_info[key] = info[key]
                info["episode"] = episode_info
                self.episode_count += 1
                if self.results_writer:
                    self.results_writer.write_row(episode_info)
                new_infos[i] = info
            self.episode_returns[i] = 0
            self.episode_lengths[i] = 0
        return obs, rewards, dones, new_infos
