"""Population evaluation: play a generation's candidates on a VecEnv, one candidate per env slot.

Candidates in; their mean episode returns, their contexts and their per-step rewards out
(:class:`PopulationEvaluator`). Jobs ``(candidate, episode)`` are handed out to env slots as a queue: a slot whose
episode ends starts the next job, reset with that job's seed (:func:`job_seeds`); all slots' actions come from
one batched forward pass of the :class:`~sb3_policysearch.episodic.actor.BatchedActor`. What comes back from the
env (observations, rewards, episode lengths) is checked with an error that names the slot and the fix; NaN
actions never reach the env (:class:`SearchDivergedError`).

Once the queue is empty, the slots whose episodes ended have nothing to play; on the VecEnvs that can step a
subset of their slots (:func:`~sb3_policysearch.common.vec_env.subset_stepper`: SB3's ``DummyVecEnv`` and the
package's ``SubsetSubprocVecEnv``) only the playing slots step, so the env executes the steps that are counted
and no more; other VecEnvs step every slot (the idle slots' transitions are neither counted nor read). Both
paths give the same returns: each episode starts from a seeded reset and its slot's actions depend on its own
observations only. On a plain ``DummyVecEnv`` with a Box observation space every VecEnv step (all slots playing
or not) goes through :func:`~sb3_policysearch.common.vec_env.padded_subset_stepper`: its one loop over the
playing envs writes their rows straight into full-size outputs, checks the rewards and lists the finished slots,
so a step's fixed cost (a few small allocations, one observation check) does not grow with the waiting slots,
and none of ``DummyVecEnv.step``'s copies (its deep copy of the infos) is paid; the infos handed to callbacks
are the envs' own dicts, as on every subset step.

The evaluator knows nothing of the search: a contextual search hands it a :class:`ContextDraw` (it asks for a
candidate once the context of the candidate's first episode is known), and the engine's hooks count the steps
and run the callbacks.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn, Protocol

import numpy as np
from stable_baselines3.common.vec_env import VecEnv

from sb3_policysearch.common.episode_buffer import (
    check_observations,
    check_rewards,
    endless_episode_error,
    resolve_episode_step_cap,
)
from sb3_policysearch.common.normalization import ObsNormalizer
from sb3_policysearch.common.vec_env import (
    PaddedStep,
    SubsetStep,
    observation_transforms,
    padded_subset_stepper,
    reset_slot,
    subset_stepper,
)
from sb3_policysearch.episodic.actor import BatchedActor, NonFiniteActionError

__all__ = [
    "UNCHANGED",
    "ContextDraw",
    "EngineHooks",
    "Evaluation",
    "EvaluatorSetup",
    "Generation",
    "JobResults",
    "LocalPopulationEvaluator",
    "PopulationEvaluation",
    "PopulationEvaluator",
    "SearchDivergedError",
    "SwarmEvaluator",
    "job_seeds",
]

UNCHANGED = (
    "Nothing of this generation was committed: the policy, the search distribution and the observation "
    "statistics are as they were, so training can go on once the env is fixed (model.set_env(...))"
)


class SearchDivergedError(ValueError):
    """The search distribution produced candidates or actions that cannot be played (NaN, inf, beyond float32),
    or its update failed numerically."""


@dataclass
class ContextDraw:
    """How a contextual search draws its candidates during the evaluation.

    :param group_size: candidates that share a reset seed (and so a context).
    :param context_dim: the context dimension ``k``.
    :param draw: ``draw(first_observation, candidate) -> (context (k,), theta (dim,))``, called once per
        candidate with the first observation of its first episode (a batch of one).
    """

    group_size: int
    context_dim: int
    draw: Callable[[Any, int], tuple[np.ndarray, np.ndarray]]


@dataclass
class Evaluation:
    """What a population evaluation gives back.

    :param returns: each candidate's mean episode return ``(n,)``.
    :param contexts: each candidate's context ``(n, k)`` (contextual search), else None.
    :param step_rewards: each candidate's per-step rewards ``(n, T)`` (the mean over its episodes, zeros after
        an episode ended) when recorded, else None.
    :param last_obs: the VecEnv's observations after the last step (the engine's ``_last_obs``).
    """

    returns: np.ndarray
    contexts: np.ndarray | None
    step_rewards: np.ndarray | None
    last_obs: Any


@dataclass
class JobResults:
    """What playing a queue of jobs gives back, per job (in the order of the queue).

    :param returns: each job's episode return (float64, summed step by step from 0) ``(m,)``.
    :param lengths: each job's episode length ``(m,)``.
    :param rewards: each job's per-step rewards (of its own length), when recorded, else None.
    :param final_infos: each job's last ``info`` (without ``terminal_observation``), when kept, else None.
    :param contexts: each candidate's context ``(n, k)`` (contextual search), else None.
    :param last_obs: the VecEnv's observations after the last step.
    """

    returns: np.ndarray
    lengths: np.ndarray
    rewards: list[np.ndarray] | None
    final_infos: list[dict[str, Any]] | None
    contexts: np.ndarray | None
    last_obs: Any


def job_seeds(
    rng: np.random.Generator, n_cand: int, n_episodes: int, common_random_numbers: bool, group_size: int | None
) -> np.ndarray:
    """The reset seed of each job ``j`` (candidate ``j % n_cand``, episode ``j // n_cand``).

    :param rng: the episode seed generator.
    :param n_cand: candidates.
    :param n_episodes: episodes per candidate.
    :param common_random_numbers: every candidate's ``e``-th episode has the same seed.
    :param group_size: with a contextual search, one seed (one context) per group of this many candidates,
        shared by their episodes (None: not contextual).
    :return: seeds ``(n_cand * n_episodes,)``.
    """
    if group_size is not None:
        group_seeds = rng.integers(0, 2**31 - 1, size=-(-n_cand // group_size))
        return np.tile(np.repeat(group_seeds, group_size)[:n_cand], n_episodes)
    if common_random_numbers:
        episode_seeds = rng.integers(0, 2**31 - 1, size=n_episodes)
        return np.repeat(episode_seeds, n_cand)  # job j plays episode j // n_cand
    return rng.integers(0, 2**31 - 1, size=n_cand * n_episodes)


def per_candidate(
    job_returns: np.ndarray, job_rewards: list[np.ndarray] | None, n_cand: int, n_episodes: int
) -> tuple[np.ndarray, np.ndarray | None]:
    """Each candidate's mean over its episodes (job ``j`` is candidate ``j % n_cand``'s episode ``j // n_cand``).

    :param job_returns: each job's return ``(n_cand * n_episodes,)``.
    :param job_rewards: each job's per-step rewards (of its own length), or None.
    :param n_cand: candidates.
    :param n_episodes: episodes per candidate.
    :return: the mean returns ``(n_cand,)`` and the mean per-step rewards ``(n_cand, T)`` (zeros after an episode
        ended; None without ``job_rewards``).
    """
    step_rewards = None
    if job_rewards is not None:
        padded = np.zeros((len(job_rewards), max(len(r) for r in job_rewards)))
        for job, r in enumerate(job_rewards):
            padded[job, : len(r)] = r
        step_rewards = padded.reshape(n_episodes, n_cand, -1).mean(axis=0)
    return job_returns.reshape(n_episodes, n_cand).mean(axis=0), step_rewards


class PopulationEvaluator:
    """Plays ``n_episodes`` episodes per candidate on a VecEnv, one candidate per env slot.

    :param env: the VecEnv.
    :param batched: the batched actor, one slot per env slot.
    :param n_episodes: episodes per candidate; its return is the mean over them.
    :param normalizer: the observation normaliser (frozen within the generation; it accumulates the
        observations of the playing slots), or None.
    :param episodes: where each finished episode's ``{"r", "l", "t"}`` goes (SB3's ``ep_info_buffer``).
    :param successes: where ``info["is_success"]`` of each finished episode goes (SB3's ``ep_success_buffer``),
        or None.
    :param start_time: ``time.time_ns()`` at the start of ``learn`` (the episodes' ``"t"``).
    :param describe_search: one line on the search's state, for error messages.
    :param count_steps: called after each VecEnv step with the transitions it counted (the playing slots).
    :param on_step: called once per VecEnv step with ``actions``, ``new_obs``, ``rewards``, ``dones`` and
        ``infos``; returning False stops the evaluation (it then returns None).
    :param record_step_rewards: keep each episode's reward sequence (``Evaluation.step_rewards``).
    :param max_episode_steps: the most steps an episode may take (None: the env's time limit, else 100_000).
    :param subset_stepping: step only the playing slots where the VecEnv can (False: every slot steps, the
        plain path).
    :param keep_final_infos: keep each job's last ``info`` (``JobResults.final_infos``, without its
        ``terminal_observation``).
    """

    def __init__(
        self,
        env: VecEnv,
        batched: BatchedActor,
        *,
        n_episodes: int,
        normalizer: ObsNormalizer | None,
        episodes: Any,
        successes: Any,
        start_time: float,
        describe_search: Callable[[], str],
        count_steps: Callable[[int], None],
        on_step: Callable[[dict[str, Any]], bool],
        record_step_rewards: bool = False,
        max_episode_steps: int | None = None,
        subset_stepping: bool = True,
        keep_final_infos: bool = False,
    ):
        self.env = env
        self.batched = batched
        self.n_episodes = int(n_episodes)
        self.normalizer = normalizer
        self.episodes = episodes
        self.successes = successes
        self.start_time = start_time
        self.describe_search = describe_search
        self.count_steps = count_steps
        self.on_step = on_step
        self.record_step_rewards = bool(record_step_rewards)
        self.max_episode_steps = max_episode_steps
        self.keep_final_infos = bool(keep_final_infos)
        self._transforms = observation_transforms(env)
        self._subset_step: SubsetStep | None = subset_stepper(env) if subset_stepping else None
        self._padded_step: PaddedStep | None = padded_subset_stepper(env) if subset_stepping else None

    def reset_slot(self, slot: int, seed: int) -> Any:
        """Reset one slot with a seed.

        :param slot: the slot.
        :param seed: its reset seed.
        :return: its first observation, as the VecEnv's wrappers hand it on.
        """
        return reset_slot(self.env, slot, seed, self._transforms)

    def evaluate(
        self, thetas: np.ndarray, obs: Any, seeds: np.ndarray, draw: ContextDraw | None = None
    ) -> Evaluation | None:
        """Play the candidates' episodes: job ``j`` is candidate ``j % n``'s episode ``j // n``, reset with
        ``seeds[j]`` (:func:`job_seeds`).

        With ``draw`` (a contextual search), ``thetas[i]`` is drawn (in place) for the context of candidate
        ``i``'s first episode.

        :param thetas: the candidates ``(n, dim)``.
        :param obs: the VecEnv's current observations (copied, not changed).
        :param seeds: each job's reset seed ``(n * n_episodes,)``.
        :param draw: the contextual search's drawer, or None.
        :return: the evaluation, or None when ``on_step`` stopped it.
        """
        n_cand = thetas.shape[0]
        played = self.play(thetas, np.tile(np.arange(n_cand), self.n_episodes), seeds, obs, draw)
        if played is None:
            return None
        returns, step_rewards = per_candidate(played.returns, played.rewards, n_cand, self.n_episodes)
        return Evaluation(
            returns=returns, contexts=played.contexts, step_rewards=step_rewards, last_obs=played.last_obs
        )

    def play(
        self,
        thetas: np.ndarray,
        job_cand: np.ndarray,
        seeds: np.ndarray,
        obs: Any,
        draw: ContextDraw | None = None,
        job_ids: np.ndarray | None = None,
    ) -> JobResults | None:
        """Play a queue of jobs, in order, on the VecEnv's slots.

        :param thetas: the candidates ``(n, dim)`` (with ``draw``: drawn in place at their first job).
        :param job_cand: each job's candidate (a row of ``thetas``) ``(m,)``.
        :param seeds: each job's reset seed ``(m,)``.
        :param obs: the VecEnv's current observations (copied, not changed).
        :param draw: the contextual search's drawer, or None.
        :param job_ids: each job's id in its generation, under which the normaliser keeps the job's observation
            sums (default ``0..m-1``).
        :return: the jobs' results, or None when ``on_step`` stopped the play.
        """
        env, batched = self.env, self.batched
        n_cand, n_slots = thetas.shape[0], env.num_envs
        n_jobs = len(job_cand)
        ids = np.arange(n_jobs) if job_ids is None else np.asarray(job_ids)
        contexts = np.zeros((n_cand, draw.context_dim)) if draw is not None else None
        drawn = np.zeros(n_cand, dtype=bool)
        job_returns = np.zeros(n_jobs)
        job_lengths = np.zeros(n_jobs, dtype=np.int64)
        job_infos: list[dict[str, Any]] | None = [{}] * n_jobs if self.keep_final_infos else None

        if isinstance(obs, dict):
            obs = {k: v.copy() for k, v in obs.items()}
        else:
            obs = np.array(obs, copy=True)
        slot_job = np.full(n_slots, -1)
        ep_return = np.zeros(n_slots)
        ep_start = np.zeros(n_slots, dtype=np.int64)  # VecEnv step at which the slot's episode started
        n_steps = 0
        record = self.record_step_rewards
        ep_rewards = np.zeros((n_slots, 256 if record else 0))  # the running episode's rewards, per slot
        job_rewards: list[np.ndarray] = [np.zeros(0)] * n_jobs
        all_slots = np.arange(n_slots)

        def start(slot: int, job: int) -> None:
            first = self.reset_slot(slot, int(seeds[job]))
            check_observations(
                {k: np.asarray(v)[None] for k, v in first.items()}
                if isinstance(first, dict)
                else np.asarray(first)[None],
                slots=[slot],
                note=UNCHANGED,
            )
            if isinstance(obs, dict):
                for k in obs:
                    obs[k][slot] = first[k]
            else:
                obs[slot] = first
            cand = job_cand[job]
            if draw is not None and contexts is not None and not drawn[cand]:
                single = {k: np.asarray(v)[None] for k, v in first.items()} if isinstance(first, dict) else first[None]
                contexts[cand], thetas[cand] = draw.draw(single, int(cand))
                drawn[cand] = True
            batched.set_slot(slot, thetas[cand])
            batched.begin_episode(slot)
            slot_job[slot] = job
            ep_start[slot] = n_steps

        step_cap = resolve_episode_step_cap(env, self.max_episode_steps)
        oldest_start = 0  # the earliest start of a running episode
        next_job = 0
        for slot in range(min(n_slots, n_jobs)):
            start(slot, next_job)
            next_job += 1
        for slot in range(n_jobs, n_slots):  # idle from the start: no earlier candidate's overflow acts there
            batched.set_slot(slot, np.zeros(batched.params.dim))
        n_finished = 0
        active = slot_job >= 0  # (both updated when a slot goes idle)
        n_active = int(active.sum())
        playing = np.flatnonzero(active)
        episodes, successes = self.episodes, self.successes
        normalizer = self.normalizer
        padded_step, subset_step = self._padded_step, self._subset_step
        finished: list[int] | None = None  # the slots whose episode ended, when the step lists them
        while n_finished < n_jobs:
            try:
                if normalizer is None:
                    actions = batched.act(obs)
                else:
                    actions = batched.act(normalizer.normalize(obs))
                    normalizer.accumulate(obs, None if n_active == n_slots else active)
            except NonFiniteActionError as exc:
                self._raise_non_finite_actions(exc, slot_job, job_cand, thetas)
            if padded_step is not None:  # a plain DummyVecEnv: its loop over the playing envs does the bookkeeping
                obs, rewards, dones, infos, finished, rewards_finite = padded_step(actions, playing, obs)
                check_observations(obs, note=UNCHANGED)
                if not rewards_finite:
                    check_rewards(rewards, note=UNCHANGED)
            else:
                if subset_step is None or n_active == n_slots:
                    obs, rewards, dones, infos = env.step(actions)
                    check_observations(obs, note=UNCHANGED)
                else:
                    obs, rewards, dones, infos = self._step_playing(obs, actions, playing)
                check_rewards(rewards, note=UNCHANGED)
            self.count_steps(n_active)
            n_steps += 1
            if n_steps - oldest_start >= step_cap:
                endless = np.flatnonzero((slot_job >= 0) & ~dones & (n_steps - ep_start >= step_cap))
                if endless.size:
                    slot = int(endless[0])
                    raise endless_episode_error(slot, n_steps - int(ep_start[slot]), step_cap, self.max_episode_steps)
            ep_return += rewards  # idle slots accumulate too: their entries are reset before they are read
            if record:
                t = n_steps - 1 - ep_start
                if t.max() >= ep_rewards.shape[1]:
                    ep_rewards = np.concatenate([ep_rewards, np.zeros_like(ep_rewards)], axis=1)
                ep_rewards[all_slots, t] = rewards
            if not self.on_step(
                {"actions": actions, "new_obs": obs, "rewards": rewards, "dones": dones, "infos": infos}
            ):
                return None
            if finished is None:
                if not dones.any():
                    continue
                finished = np.flatnonzero(dones & active).tolist()
            elif not finished:
                continue
            if normalizer is not None:
                normalizer.close_rows(finished, [int(ids[slot_job[slot]]) for slot in finished])
            for slot in finished:
                job = slot_job[slot]
                length = n_steps - int(ep_start[slot])
                job_returns[job] = ep_return[slot]
                job_lengths[job] = length
                if record:
                    job_rewards[job] = ep_rewards[slot, :length].copy()
                if job_infos is not None:
                    job_infos[job] = {k: v for k, v in infos[slot].items() if k != "terminal_observation"}
                elapsed = (time.time_ns() - self.start_time) / 1e9
                episodes.append({"r": float(ep_return[slot]), "l": length, "t": elapsed})
                if successes is not None:
                    success = infos[slot].get("is_success")
                    if success is not None:
                        successes.append(success)
                n_finished += 1
                ep_return[slot] = 0.0
                if next_job < n_jobs:
                    start(slot, next_job)
                    next_job += 1
                else:
                    slot_job[slot] = -1
                    active[slot] = False
                    n_active -= 1
                    playing = np.flatnonzero(active)
                    batched.set_slot(slot, np.zeros(batched.params.dim))  # (its actions are not read)
            finished = None
            oldest_start = int(ep_start[active].min()) if n_active else n_steps
        return JobResults(
            returns=job_returns,
            lengths=job_lengths,
            rewards=job_rewards if record else None,
            final_infos=job_infos,
            contexts=contexts,
            last_obs=obs,
        )

    def _step_playing(
        self, obs: Any, actions: np.ndarray, playing: np.ndarray
    ) -> tuple[Any, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step the playing slots only; the idle slots keep their observations, with reward 0, not done and an
        empty info.

        :param obs: the observations of every slot before the step.
        :param actions: the actions of every slot.
        :param playing: the playing slots.
        :return: observations, rewards, dones and infos of every slot, as ``VecEnv.step`` gives them.
        """
        assert self._subset_step is not None
        sub_obs, sub_rewards, sub_dones, sub_infos = self._subset_step(actions, playing)
        check_observations(sub_obs, slots=playing, note=UNCHANGED)  # type: ignore[arg-type]
        n_slots = self.env.num_envs
        if isinstance(obs, dict):
            assert isinstance(sub_obs, dict)
            obs = {k: v.copy() for k, v in obs.items()}
            for k in obs:
                obs[k][playing] = sub_obs[k]
        else:
            obs = obs.copy()
            obs[playing] = sub_obs
        rewards = np.zeros(n_slots, dtype=sub_rewards.dtype)
        rewards[playing] = sub_rewards
        dones = np.zeros(n_slots, dtype=bool)
        dones[playing] = sub_dones
        infos: list[dict[str, Any]] = [{} for _ in range(n_slots)]
        for slot, info in zip(playing.tolist(), sub_infos, strict=True):
            infos[slot] = info
        return obs, rewards, dones, infos

    def _raise_non_finite_actions(
        self, exc: NonFiniteActionError, slot_job: np.ndarray, job_cand: np.ndarray, thetas: np.ndarray
    ) -> NoReturn:
        """Re-raise NaN actions with the candidates that produced them and the optimizer's state.

        :param exc: the batched actor's error (its ``slots``).
        :param slot_job: the job of each slot (-1: idle).
        :param job_cand: the candidate of each job.
        :param thetas: the generation's candidates.
        :raises SearchDivergedError: always.
        """
        playing = [s for s in exc.slots if slot_job[s] >= 0]
        slots = playing or exc.slots
        cands = [int(job_cand[slot_job[s]]) for s in slots if slot_job[s] >= 0]
        largest = float(np.max(np.abs(thetas[cands]))) if cands else float("nan")
        raise SearchDivergedError(
            f"the actor produced NaN actions in VecEnv slots {slots[:10]} (candidates {cands[:10]}, largest "
            f"|parameter| {largest:.3g}) from finite observations; nothing was sent to the env. The search: "
            f"{self.describe_search()}. Its candidates overflow the policy: pass on_stop='restart' to "
            "re-initialise the search when its stop() criteria fire, a smaller sigma, or normalize_obs=True"
        ) from exc


class SwarmEvaluator(PopulationEvaluator):
    """Plays one candidate per copy of a :class:`~sb3_policysearch.multiagent.ParameterSharingVecEnv`.

    A candidate is one copy of the swarm: every agent of the copy acts with the candidate's parameters, the copy
    is reset (with the job's seed) as a whole, and the candidate's episode return is the team return, the mean
    over the copy's agents of their returns (a dead agent's padded steps add 0). An episode ends when its copy
    ends (every agent done). Only the copies that play step (``step_copies``); ``count_steps`` counts agent steps
    (the copy's live and padded slots), as the action-based algorithms count them. Arguments as
    :class:`PopulationEvaluator`'s, with ``env`` a ``ParameterSharingVecEnv`` under passive wrappers only.
    """

    def evaluate(
        self, thetas: np.ndarray, obs: Any, seeds: np.ndarray, draw: ContextDraw | None = None
    ) -> Evaluation | None:
        """Play the candidates' episodes, one copy each.

        :param thetas: the candidates ``(n, dim)``.
        :param obs: the VecEnv's current observations (copied, not changed).
        :param seeds: each job's reset seed ``(n * n_episodes,)`` (job ``j``: candidate ``j % n``).
        :param draw: must be None (contextual search plays single-agent slots).
        :return: the evaluation, or None when ``on_step`` stopped it.
        :raises ValueError: with a contextual ``draw``.
        """
        if draw is not None:
            raise ValueError("contextual search is not supported on a ParameterSharingVecEnv (a copy has no context)")
        swarm: Any = self.env.unwrapped
        n_copies, n_agents = len(swarm.envs), swarm.n_agents
        n_cand = thetas.shape[0]
        n_jobs = n_cand * self.n_episodes
        job_cand = np.tile(np.arange(n_cand), self.n_episodes)
        job_returns = np.zeros(n_jobs)
        obs = np.array(obs, copy=True)
        copy_job = np.full(n_copies, -1)
        ep_return = np.zeros(n_copies)
        ep_start = np.zeros(n_copies, dtype=np.int64)
        record = self.record_step_rewards
        job_rewards: list[list[float]] = [[] for _ in range(n_jobs)]
        n_steps = 0

        def start(copy: int, job: int) -> None:
            slots = swarm.copy_slots(copy)
            first = swarm.reset_copy(copy, int(seeds[job]))
            check_observations(first, slots=list(slots), note=UNCHANGED)
            obs[slots.start : slots.stop] = first
            for slot in slots:
                self.batched.set_slot(slot, thetas[job_cand[job]])
                self.batched.begin_episode(slot)
            copy_job[copy] = job
            ep_return[copy] = 0.0
            ep_start[copy] = n_steps

        step_cap = resolve_episode_step_cap(self.env, self.max_episode_steps)
        next_job = 0
        for copy in range(min(n_copies, n_jobs)):
            start(copy, next_job)
            next_job += 1
        n_finished = 0
        while n_finished < n_jobs:
            playing = np.flatnonzero(copy_job >= 0)
            live = swarm.active_slots & np.repeat(copy_job >= 0, n_agents)
            try:
                if self.normalizer is None:
                    actions = self.batched.act(obs)
                else:
                    actions = self.batched.act(self.normalizer.normalize(obs))
                    self.normalizer.accumulate(obs, live)
            except NonFiniteActionError as exc:
                self._raise_non_finite_actions(exc, np.repeat(copy_job, n_agents), job_cand, thetas)
            obs, rewards, dones, infos = swarm.step_copies(actions, playing)
            check_observations(obs, note=UNCHANGED)
            check_rewards(rewards, note=UNCHANGED)
            self.count_steps(playing.size * n_agents)
            n_steps += 1
            team = rewards.reshape(n_copies, n_agents).mean(axis=1)
            ep_return += team
            if record:
                for copy in playing.tolist():
                    job_rewards[copy_job[copy]].append(float(team[copy]))
            if not self.on_step(
                {"actions": actions, "new_obs": obs, "rewards": rewards, "dones": dones, "infos": infos}
            ):
                return None
            for copy in playing.tolist():
                if not swarm.copies_ended[copy]:
                    if n_steps - ep_start[copy] >= step_cap:
                        slot = swarm.copy_slots(copy).start
                        raise endless_episode_error(
                            slot, n_steps - int(ep_start[copy]), step_cap, self.max_episode_steps
                        )
                    continue
                job_returns[copy_job[copy]] = ep_return[copy]
                elapsed = (time.time_ns() - self.start_time) / 1e9
                self.episodes.append({"r": float(ep_return[copy]), "l": n_steps - int(ep_start[copy]), "t": elapsed})
                if self.successes is not None:
                    flags = [infos[s]["is_success"] for s in swarm.copy_slots(copy) if "is_success" in infos[s]]
                    if flags:
                        self.successes.append(bool(np.mean(flags) >= 0.5))
                n_finished += 1
                if next_job < n_jobs:
                    start(copy, next_job)
                    next_job += 1
                else:
                    copy_job[copy] = -1
        rewards_of_jobs = [np.asarray(r) for r in job_rewards] if record else None
        returns, step_rewards = per_candidate(job_returns, rewards_of_jobs, n_cand, self.n_episodes)
        return Evaluation(returns=returns, contexts=None, step_rewards=step_rewards, last_obs=obs)


@dataclass(frozen=True)
class EvaluatorSetup:
    """What a population evaluator plays on, handed over by the engine before each generation.

    :param env: the training VecEnv (its ``num_envs`` slots set the local schedule).
    :param batched: the batched actor, one slot per env slot.
    :param policy: the policy whose actor the candidates parametrise.
    :param actor: the policy's searched parameters (names, shapes, the vector's layout).
    :param env_id: the registered env id the model was built from, or None (a VecEnv passed in).
    :param record_step_rewards: keep each episode's reward sequence (PI2-CMA's per-step costs).
    :param max_episode_steps: the most steps an episode may take (None: the env's time limit, else 100_000).
    :param swarm: the env is a ParameterSharingVecEnv (one candidate per copy).
    """

    env: VecEnv
    batched: BatchedActor
    policy: Any
    actor: Any
    env_id: str | None
    record_step_rewards: bool
    max_episode_steps: int | None
    swarm: bool


@dataclass(frozen=True)
class Generation:
    """One generation's jobs: job ``j`` is candidate ``j % n``'s episode ``j // n``.

    :param thetas: the candidates ``(n, dim)`` (contextual search: zeros, drawn in place through ``draw``).
    :param seeds: each job's reset seed ``(n * n_episodes,)``, drawn by the engine (:func:`job_seeds`).
    :param n_episodes: episodes per candidate.
    :param draw: the contextual search's drawer, or None.
    :param obs: the training env's current observations (the engine's ``_last_obs``).
    """

    thetas: np.ndarray
    seeds: np.ndarray
    n_episodes: int
    draw: ContextDraw | None
    obs: Any


@dataclass(frozen=True)
class EngineHooks:
    """The engine's side of an evaluation: counters, callbacks and the buffers that finished episodes go to.

    :param count_steps: called with the transitions each VecEnv step counted (``num_timesteps``).
    :param on_step: called once per VecEnv step (the callbacks' ``on_step``); False stops the evaluation.
    :param normalizer: the observation normaliser (frozen within the generation; it collects the observations
        played), or None.
    :param episodes: SB3's ``ep_info_buffer`` (``{"r", "l", "t"}`` per finished episode).
    :param successes: SB3's ``ep_success_buffer``, or None.
    :param start_time: ``time.time_ns()`` at the start of ``learn``.
    :param describe_search: one line on the search's state, for error messages.
    """

    count_steps: Callable[[int], None]
    on_step: Callable[[dict[str, Any]], bool]
    normalizer: ObsNormalizer | None
    episodes: Any
    successes: Any
    start_time: float
    describe_search: Callable[[], str]


class PopulationEvaluation(Protocol):
    """What an episodic algorithm's ``population_evaluator=`` takes: something that plays a generation's jobs
    and gives back each candidate's mean return (:class:`LocalPopulationEvaluator` plays them on the training
    env; ``sb3_policysearch.distributed.RayPopulationEvaluator`` on Ray workers). For the same seeds, every
    evaluator must give the same results.
    """

    def setup(self, setup: EvaluatorSetup) -> None:
        """Take the env and policy to play on; called before every generation (cheap when nothing changed).

        :param setup: the engine's env, actor and settings.
        """

    def evaluate(self, generation: Generation, hooks: EngineHooks) -> Evaluation | None:
        """Play a generation.

        :param generation: the candidates, their seeds and the contextual drawer.
        :param hooks: the engine's counters, callbacks and buffers.
        :return: the evaluation, or None when a callback stopped it.
        """

    def close(self) -> None:
        """Release what the evaluator holds (workers, processes); the engine never calls it."""


class LocalPopulationEvaluator:
    """The default population evaluator: plays the jobs on the training VecEnv's own slots
    (:class:`PopulationEvaluator`, or :class:`SwarmEvaluator` on a ParameterSharingVecEnv)."""

    def __init__(self) -> None:
        self._setup: EvaluatorSetup | None = None

    def setup(self, setup: EvaluatorSetup) -> None:
        """Take the env and the batched actor to play on.

        :param setup: the engine's env, actor and settings.
        """
        self._setup = setup

    def evaluate(self, generation: Generation, hooks: EngineHooks) -> Evaluation | None:
        """Play the generation on the training env.

        :param generation: the candidates, their seeds and the contextual drawer.
        :param hooks: the engine's counters, callbacks and buffers.
        :return: the evaluation, or None when a callback stopped it.
        """
        setup = self._setup
        assert setup is not None, "setup() comes first"
        evaluator_class = SwarmEvaluator if setup.swarm else PopulationEvaluator
        evaluator = evaluator_class(
            setup.env,
            setup.batched,
            n_episodes=generation.n_episodes,
            normalizer=hooks.normalizer,
            episodes=hooks.episodes,
            successes=hooks.successes,
            start_time=hooks.start_time,
            describe_search=hooks.describe_search,
            count_steps=hooks.count_steps,
            on_step=hooks.on_step,
            record_step_rewards=setup.record_step_rewards,
            max_episode_steps=setup.max_episode_steps,
        )
        return evaluator.evaluate(generation.thetas, generation.obs, generation.seeds, generation.draw)

    def close(self) -> None:
        """Nothing to release."""
        self._setup = None
