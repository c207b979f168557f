"""A generation played elsewhere, finished here: chunks of jobs played on other VecEnvs (Ray workers) are merged in
job order, and the engine's hooks run as the local evaluator would have run them on the training env's slots.

The local evaluator's schedule is a function of the job lengths and the number of slots alone: jobs start in index
order, slots that finish at the same step take the next jobs in ascending slot order, and a job of length ``L``
started at step ``s`` ends at step ``s + L``. :func:`replay_local_schedule` walks that schedule, so that
``num_timesteps`` at every callback call, the number of calls, the episodes' order in ``ep_info_buffer`` and a
callback's stop are those of a local run with the same ``n_envs``. What the callbacks cannot see: the actions and
observations (``None``: they stayed on the workers) and the infos of steps that did not end an episode (``{}``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_policysearch.common.normalization import JobMoments
from sb3_policysearch.episodic.evaluation import EngineHooks, Evaluation, JobResults, per_candidate

__all__ = ["ChunkResult", "finish_generation", "merge_chunks", "replay_local_schedule"]


@dataclass
class ChunkResult:
    """What a worker sends back for a chunk of jobs.

    :param jobs: the job ids ``(m,)``.
    :param results: the jobs' returns, lengths, per-step rewards and final infos (in the order of ``jobs``).
    :param moments: the jobs' observation sums (one entry per statistics group), or None without a normaliser.
    :param busy_s: the seconds the worker spent in the chunk.
    """

    jobs: np.ndarray
    results: JobResults
    moments: list[JobMoments] | None
    busy_s: float


def merge_chunks(chunks: list[ChunkResult], n_jobs: int) -> JobResults:
    """The chunks' results in job order.

    :param chunks: chunks that cover the jobs ``0..n_jobs-1`` once each, in any order.
    :param n_jobs: the generation's jobs.
    :return: returns, lengths, per-step rewards and final infos of every job.
    :raises ValueError: when a job is missing or played twice.
    """
    returns = np.zeros(n_jobs)
    lengths = np.zeros(n_jobs, dtype=np.int64)
    rewards: list[np.ndarray] = [np.zeros(0)] * n_jobs
    infos: list[dict[str, Any]] = [{}] * n_jobs
    seen = np.zeros(n_jobs, dtype=np.int64)
    for chunk in chunks:
        r = chunk.results
        assert r.rewards is not None and r.final_infos is not None, "workers record rewards and final infos"
        for k, job in enumerate(chunk.jobs.tolist()):
            returns[job] = r.returns[k]
            lengths[job] = r.lengths[k]
            rewards[job] = r.rewards[k]
            infos[job] = r.final_infos[k]
            seen[job] += 1
    if not bool(np.all(seen == 1)):
        raise ValueError(
            f"the chunks play jobs {np.flatnonzero(seen == 0)[:10].tolist()} not at all and "
            f"{np.flatnonzero(seen > 1)[:10].tolist()} more than once"
        )
    return JobResults(returns, lengths, rewards, infos, None, None)


def replay_local_schedule(jobs: JobResults, n_slots: int, hooks: EngineHooks) -> bool:
    """Run the engine's hooks as the local evaluator would on ``n_slots`` slots: per VecEnv step,
    ``count_steps(playing slots)`` and ``on_step(...)`` (the rewards of the playing slots, the slots whose episode
    ended, their final infos); then, per finished slot in slot order, the episode into ``hooks.episodes`` and
    its ``is_success`` into ``hooks.successes``.

    :param jobs: every job's return, length, per-step rewards and final info, in job order.
    :param n_slots: the training env's slots.
    :param hooks: the engine's hooks.
    :return: False when ``on_step`` stopped it (at the step where the local run would have stopped).
    """
    assert jobs.rewards is not None and jobs.final_infos is not None
    n_jobs = len(jobs.lengths)
    lengths = jobs.lengths.tolist()
    slot_job = [-1] * n_slots
    slot_start = [0] * n_slots
    next_job = 0
    for slot in range(min(n_slots, n_jobs)):
        slot_job[slot] = next_job
        next_job += 1
    n_active = min(n_slots, n_jobs)
    n_finished, step = 0, 0
    while n_finished < n_jobs:
        hooks.count_steps(n_active)
        step += 1
        rewards = np.zeros(n_slots, dtype=np.float32)
        dones = np.zeros(n_slots, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(n_slots)]
        finished = []
        for slot, job in enumerate(slot_job):
            if job < 0:
                continue
            t = step - slot_start[slot]
            rewards[slot] = jobs.rewards[job][t - 1]
            if t == lengths[job]:
                finished.append(slot)
                dones[slot] = True
                infos[slot] = jobs.final_infos[job]
        if not hooks.on_step({"actions": None, "new_obs": None, "rewards": rewards, "dones": dones, "infos": infos}):
            return False
        for slot in finished:
            job = slot_job[slot]
            elapsed = (time.time_ns() - hooks.start_time) / 1e9
            hooks.episodes.append({"r": float(jobs.returns[job]), "l": lengths[job], "t": elapsed})
            if hooks.successes is not None:
                success = infos[slot].get("is_success")
                if success is not None:
                    hooks.successes.append(success)
            n_finished += 1
            if next_job < n_jobs:
                slot_job[slot], slot_start[slot] = next_job, step
                next_job += 1
            else:
                slot_job[slot] = -1
                n_active -= 1
    return True


def finish_generation(
    chunks: list[ChunkResult],
    n_cand: int,
    n_episodes: int,
    n_slots: int,
    hooks: EngineHooks,
    record_step_rewards: bool,
    contexts: np.ndarray | None,
    last_obs: Any,
) -> Evaluation | None:
    """Merge a generation's chunks, replay the local schedule and hand the observation sums to the engine's
    normaliser (merged at its commit in job order).

    :param chunks: the accepted chunks (each job once).
    :param n_cand: candidates.
    :param n_episodes: episodes per candidate.
    :param n_slots: the training env's slots (the schedule replayed).
    :param hooks: the engine's hooks.
    :param record_step_rewards: return the per-step rewards (PI2-CMA).
    :param contexts: the candidates' contexts (contextual search), or None.
    :param last_obs: what the engine keeps as the env's observations (the training env did not step).
    :return: the evaluation, or None when a callback stopped it (then nothing reaches the normaliser).
    """
    jobs = merge_chunks(chunks, n_cand * n_episodes)
    if not replay_local_schedule(jobs, n_slots, hooks):
        return None
    if hooks.normalizer is not None:
        for chunk in chunks:
            assert chunk.moments is not None, "a normaliser needs the workers' observation sums"
            hooks.normalizer.add_pending_jobs(chunk.moments)
    returns, step_rewards = per_candidate(
        jobs.returns, jobs.rewards if record_step_rewards else None, n_cand, n_episodes
    )
    return Evaluation(returns=returns, contexts=contexts, step_rewards=step_rewards, last_obs=last_obs)
