"""The Ray population evaluator: a generation's jobs are played on Ray workers, with the local evaluator's results.

Each worker (:class:`~sb3_policysearch.distributed.worker.EvaluatorWorker`, a Ray actor) owns env copies and a copy
of the policy. A generation goes out as one object (the candidates and the frozen observation normaliser) and
contiguous chunks of jobs; each worker keeps two chunks queued, and results land in job-indexed arrays, so the
load balancing follows the workers' speed without touching the result. The driver then replays the local
evaluator's schedule (:mod:`sb3_policysearch.episodic.replay`) for the callbacks and merges the observation sums
in job order. Same seeds, same bits as the local evaluator on a ``DummyVecEnv`` of the same env (for policies on
the numpy path and time-indexed policies; docs/distributed.md).

A worker that dies mid-generation is replaced by a fresh one, and the chunks it held go back to the front of the
queue; only accepted chunks count, so the generation's result is the fault-free one.
"""

from __future__ import annotations

import hashlib
import platform
import time
import warnings
import weakref
from collections import deque
from collections.abc import Callable
from copy import deepcopy
from typing import Any

import numpy as np

from sb3_policysearch.distributed._ray import free_cpus, release_session, require_ray, use_session
from sb3_policysearch.distributed.worker import (
    EvaluatorWorker,
    GenerationShared,
    PolicyBlueprint,
    WorkerInfo,
    build_versions,
)
from sb3_policysearch.episodic.contexts import batch_of_one
from sb3_policysearch.episodic.evaluation import EngineHooks, Evaluation, EvaluatorSetup, Generation
from sb3_policysearch.episodic.replay import ChunkResult, finish_generation

__all__ = ["RayPopulationEvaluator", "WorkerLostError"]


def _fixed_state_digest(policy: Any, actor: Any) -> str:
    """A digest of the policy's state outside the searched vector (buffers such as a primitive's goal, frozen
    layers): when it changes (``policy.fit``, ``load_state_dict``), the workers' copies are rebuilt."""
    searched = set(actor.names)
    digest = hashlib.sha256()
    for name, tensor in policy.state_dict().items():
        if name not in searched:
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


class WorkerLostError(RuntimeError):
    """Ray workers kept dying on the same jobs (or could not be replaced): nothing of the generation was
    committed."""


class RayPopulationEvaluator:
    """Plays each generation's episodes on Ray workers (``population_evaluator=`` of every episodic algorithm).

    Ray starts on first use: an instance already initialised is used as it is; otherwise ``ray.init(address)``
    joins the cluster at ``address`` (None: ``RAY_ADDRESS``, then a ``ray start`` cluster on this machine, else a
    new local instance, shut down again by :meth:`close`). Use it as a context manager, or call :meth:`close`.

    :param num_workers: Ray actors, each with its own env copies and policy copy.
    :param envs_per_worker: env copies per worker (the slots it plays jobs on).
    :param jobs_per_task: jobs per chunk sent to a worker (None: ``envs_per_worker``).
    :param cpus_per_worker: CPUs Ray reserves per worker (fractions share a core; also the torch threads, at
        least 1).
    :param address: the Ray cluster to join, or None.
    :param env_fn: a function that makes one env (a gymnasium env; defined at module level, so that it pickles),
        or None to build the env from the id the model was made from (``CMAES("LinearPolicy", "Swimmer-v5")``).
    :param runtime_env: Ray's ``runtime_env`` for the workers.
    :param log_to_driver: print the workers' output here.
    :param max_chunk_retries: how often a chunk whose worker died is played again before :class:`WorkerLostError`.
    :param startup_timeout_s: seconds to wait for a worker to start.
    """

    def __init__(
        self,
        num_workers: int = 2,
        envs_per_worker: int = 1,
        jobs_per_task: int | None = None,
        cpus_per_worker: float = 1.0,
        address: str | None = None,
        env_fn: Callable[[], Any] | None = None,
        runtime_env: dict[str, Any] | None = None,
        log_to_driver: bool = True,
        max_chunk_retries: int = 2,
        startup_timeout_s: float = 300.0,
    ):
        ray = require_ray()
        for name, value in (("num_workers", num_workers), ("envs_per_worker", envs_per_worker)):
            if int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if jobs_per_task is not None and int(jobs_per_task) < 1:
            raise ValueError(f"jobs_per_task must be >= 1 (or None: envs_per_worker), got {jobs_per_task}")
        if not float(cpus_per_worker) > 0:
            raise ValueError(f"cpus_per_worker must be > 0, got {cpus_per_worker}")
        if env_fn is not None:
            if not callable(env_fn):
                raise ValueError(f"env_fn must be a function that makes one env, got {env_fn!r}")
            try:
                ray.cloudpickle.dumps(env_fn)
            except Exception as exc:
                raise ValueError(
                    f"env_fn cannot be sent to Ray workers, it does not pickle ({type(exc).__name__}: {exc}): define "
                    "it at module level and build the env inside it (no locks, open files or live envs in its closure)"
                ) from exc
        self.num_workers = int(num_workers)
        self.envs_per_worker = int(envs_per_worker)
        self.jobs_per_task = int(jobs_per_task) if jobs_per_task is not None else self.envs_per_worker
        self.cpus_per_worker = float(cpus_per_worker)
        self.address = address
        self.env_fn = env_fn
        self.runtime_env = runtime_env
        self.log_to_driver = bool(log_to_driver)
        self.max_chunk_retries = int(max_chunk_retries)
        self.startup_timeout_s = float(startup_timeout_s)
        #: what the last generation cost: ``workers``, ``replaced_workers`` (``replaced_workers_total`` since
        #: this evaluator was made), ``resubmitted_chunks``, ``generation_ms`` (wall time) and ``overhead_ms``
        #: (wall time minus the busiest worker's time in tasks)
        self.stats: dict[str, float] = {}
        self._workers: list[Any] = []
        self._session = False
        self._key: tuple[Any, ...] | None = None
        self._policy: Callable[[], Any] = lambda: None  # (a weak reference: ids of dead policies are reused)
        self._setup: EvaluatorSetup | None = None
        self._source: str | Callable[[], Any] | None = None
        self._blueprint: PolicyBlueprint | None = None

    # ------------------------------------------------------------------ life cycle
    def __enter__(self) -> RayPopulationEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the workers, and the Ray instance if this evaluator started it."""
        self._stop_workers()
        self._key = None
        if self._session:
            self._session = False
            release_session()

    def _stop_workers(self) -> None:
        if self._workers:
            ray = require_ray()
            for worker in self._workers:
                ray.kill(worker, no_restart=True)
        self._workers = []

    def setup(self, setup: EvaluatorSetup) -> None:
        """Take the engine's policy and env; (re)starts the workers when the policy or the env source changed.

        :param setup: the engine's env, actor and settings.
        :raises ValueError: for a ParameterSharingVecEnv, or when there is no way to build the env on workers.
        """
        if setup.swarm:
            raise ValueError(
                "RayPopulationEvaluator does not play ParameterSharingVecEnv swarms yet: use the local evaluator "
                "(population_evaluator=None)"
            )
        source = self.env_fn if self.env_fn is not None else setup.env_id
        if source is None:
            raise ValueError(
                "RayPopulationEvaluator cannot build this model's env on its workers: the model was given a VecEnv, "
                "not an env id. Pass RayPopulationEvaluator(env_fn=make_env) with a module-level function that "
                "makes one env, or build the model from a registered env id (CMAES('LinearPolicy', 'Swimmer-v5'))"
            )
        key = (source, setup.max_episode_steps, _fixed_state_digest(setup.policy, setup.actor))
        self._setup = setup
        if self._workers and key == self._key and self._policy() is setup.policy:
            return
        self._stop_workers()
        self._key, self._source, self._policy = key, source, weakref.ref(setup.policy)
        self._blueprint = PolicyBlueprint.of(setup.policy, setup.actor)
        self._start()

    def _start(self) -> None:
        ray = require_ray()
        if not self._session:
            self._session = use_session(self.address, self.runtime_env, self.log_to_driver)
        need = self.num_workers * self.cpus_per_worker
        available, total = free_cpus(need, min(self.startup_timeout_s, 10.0))
        if available < need:
            raise ValueError(
                f"{self.num_workers} workers x {self.cpus_per_worker} CPUs = {need} CPUs, but the Ray instance has "
                f"{available} free (of {total}): the workers would wait forever. "
                "Pass fewer workers or a fraction of a CPU each (cpus_per_worker=0.5), or add nodes"
            )
        self._blueprint_ref = ray.put(self._blueprint)
        self._workers = [self._spawn() for _ in range(self.num_workers)]
        infos = self._wait_started(self._workers)
        self._check_versions(infos)

    def _spawn(self) -> Any:
        ray = require_ray()
        assert self._setup is not None
        actor_class = ray.remote(num_cpus=self.cpus_per_worker, max_restarts=0, max_task_retries=0)(EvaluatorWorker)
        return actor_class.remote(
            self._blueprint_ref,
            self._source,
            self.envs_per_worker,
            self._setup.max_episode_steps,
            max(1, int(self.cpus_per_worker)),
        )

    def _wait_started(self, workers: list[Any]) -> list[WorkerInfo]:
        ray = require_ray()
        try:
            return list(ray.get([w.info.remote() for w in workers], timeout=self.startup_timeout_s))
        except ray.exceptions.GetTimeoutError as exc:
            self._stop_workers()
            raise RuntimeError(
                f"Ray workers did not start within startup_timeout_s={self.startup_timeout_s} s (is the cluster "
                "short of CPUs, or is the env slow to build?)"
            ) from exc
        except ray.exceptions.RayError as exc:
            self._stop_workers()
            raise RuntimeError(f"a Ray worker failed to start (building its env or its policy): {exc}") from exc

    @staticmethod
    def _check_versions(infos: list[WorkerInfo]) -> None:
        here = build_versions()
        for info in infos:
            if info.versions != here or info.machine != platform.machine():
                warnings.warn(
                    f"a Ray worker runs {info.versions} on {info.machine}, the driver {here} on {platform.machine()}: "
                    "results may differ from a local run in the last bits (identical results need the same builds "
                    "on the same CPU type)",
                    stacklevel=4,
                )
                return

    # ------------------------------------------------------------------ a generation
    def evaluate(self, generation: Generation, hooks: EngineHooks) -> Evaluation | None:
        """Play a generation on the workers, then replay the local schedule for the callbacks.

        :param generation: the candidates, their seeds and the contextual drawer.
        :param hooks: the engine's counters, callbacks and buffers.
        :return: the evaluation, or None when a callback stopped it.
        """
        ray = require_ray()
        setup = self._setup
        assert setup is not None and self._workers, "setup() comes first"
        start = time.perf_counter()
        thetas, seeds = generation.thetas, np.asarray(generation.seeds)
        n_cand, n_jobs = thetas.shape[0], len(seeds)
        job_cand = np.tile(np.arange(n_cand), generation.n_episodes)
        contexts = None
        if generation.draw is not None:
            contexts = self._draw_contexts(generation)
        normalizer = None if hooks.normalizer is None else hooks.normalizer.frozen()
        shared = ray.put(GenerationShared(np.array(thetas, copy=True), normalizer, hooks.describe_search()))
        chunks = [np.arange(a, min(a + self.jobs_per_task, n_jobs)) for a in range(0, n_jobs, self.jobs_per_task)]
        results = self._play_chunks(shared, chunks, job_cand, seeds)
        busiest = max(sum(r.busy_s for r in rs) for rs in results.values()) if results else 0.0
        accepted = [r for rs in results.values() for r in rs]
        wall = time.perf_counter() - start
        self.stats.update(
            workers=len(self._workers), generation_ms=1e3 * wall, overhead_ms=1e3 * max(wall - busiest, 0.0)
        )
        return finish_generation(
            accepted,
            n_cand,
            generation.n_episodes,
            setup.env.num_envs,
            hooks,
            setup.record_step_rewards,
            contexts,
            generation.obs,
        )

    def _draw_contexts(self, generation: Generation) -> np.ndarray:
        """Phase 1 of a contextual generation: each group's first observation (one reset per group seed, spread
        over the workers), then each candidate drawn for its context in candidate order, as the local evaluator
        draws them (it starts jobs in index order).

        :param generation: the generation (``thetas`` are drawn in place).
        :return: the candidates' contexts ``(n, k)``.
        """
        ray = require_ray()
        draw = generation.draw
        assert draw is not None
        n_cand = generation.thetas.shape[0]
        group_seeds = [int(s) for s in np.asarray(generation.seeds)[0 : n_cand : draw.group_size]]
        n_workers = len(self._workers)
        parts = [group_seeds[w::n_workers] for w in range(n_workers)]
        answers: list[Any] = [None] * n_workers
        for attempt in range(self.max_chunk_retries + 1):
            refs = {
                w: self._workers[w].first_observations.remote(p)
                for w, p in enumerate(parts)
                if p and answers[w] is None
            }
            lost = []
            for w, ref in refs.items():
                try:
                    answers[w] = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    raise self._user_error(exc, "resetting for the contexts") from None
                except self._lost_errors() as exc:
                    lost.append(w)
                    if attempt == self.max_chunk_retries:
                        raise WorkerLostError(
                            f"Ray workers died resetting for the contexts of seeds {parts[w]}; nothing was committed. "
                            f"The last error: {exc}"
                        ) from exc
            for w in lost:
                self._replace(w)
            if not lost:
                break
        firsts: list[Any] = [None] * len(group_seeds)
        for w, answer in enumerate(answers):
            for k, first in enumerate(answer or []):
                firsts[w + k * n_workers] = first
        contexts = np.zeros((n_cand, draw.context_dim))
        for cand in range(n_cand):
            single = batch_of_one(deepcopy(firsts[cand // draw.group_size]))  # (a copy: Ray's arrays are read-only)
            contexts[cand], generation.thetas[cand] = draw.draw(single, cand)
        return contexts

    @staticmethod
    def _lost_errors() -> tuple[type[BaseException], ...]:
        """What Ray raises when a worker (or the node holding a result) is gone."""
        ex = require_ray().exceptions
        return (ex.RayActorError, ex.WorkerCrashedError, ex.OutOfMemoryError, ex.ObjectLostError)

    def _on_submit(self, chunk: int, worker: int) -> None:
        """Called after each chunk goes out (a seam for fault-injection tests).

        :param chunk: the chunk index.
        :param worker: the worker's index.
        """

    def _play_chunks(
        self, shared: Any, chunks: list[np.ndarray], job_cand: np.ndarray, seeds: np.ndarray
    ) -> dict[int, list[ChunkResult]]:
        """Hand the chunks out (two queued per worker), replacing workers that die.

        :return: the accepted chunk results, per worker index.
        """
        ray = require_ray()
        queue = deque(range(len(chunks)))
        tries = [0] * len(chunks)
        in_flight: dict[Any, tuple[int, int]] = {}
        accepted: dict[int, list[ChunkResult]] = {w: [] for w in range(len(self._workers))}

        def submit(worker: int) -> None:
            while queue and sum(1 for _, w in in_flight.values() if w == worker) < 2:
                chunk = queue.popleft()
                tries[chunk] += 1
                jobs = chunks[chunk]
                ref = self._workers[worker].play.remote(shared, jobs, job_cand[jobs], seeds[jobs])
                in_flight[ref] = (chunk, worker)
                self._on_submit(chunk, worker)

        for worker in range(len(self._workers)):
            submit(worker)
        try:
            self._collect(in_flight, queue, tries, accepted, chunks, job_cand, seeds, submit)
        finally:
            for ref in in_flight:  # (after an error: nothing of this generation is waited for)
                ray.cancel(ref)
        return accepted

    def _collect(
        self,
        in_flight: dict[Any, tuple[int, int]],
        queue: deque[int],
        tries: list[int],
        accepted: dict[int, list[ChunkResult]],
        chunks: list[np.ndarray],
        job_cand: np.ndarray,
        seeds: np.ndarray,
        submit: Callable[[int], None],
    ) -> None:
        """Wait for the chunks in flight, accepting results, replacing dead workers (their chunks go back to the
        front of the queue, for any worker with room) and refilling the workers."""
        ray = require_ray()
        lost_errors = self._lost_errors()
        replaced = resubmitted = 0
        while in_flight:
            (ref,), _ = ray.wait(list(in_flight), num_returns=1)
            chunk, worker = in_flight.pop(ref)
            try:
                result = ray.get(ref)
            except lost_errors as exc:
                others = [r for r, (_, w) in in_flight.items() if w == worker]
                held = sorted([chunk] + [in_flight.pop(r)[0] for r in others])
                over = [c for c in held if tries[c] > self.max_chunk_retries]
                if over or replaced >= 2 * len(self._workers):
                    bad = chunks[over[0] if over else held[0]]
                    raise WorkerLostError(
                        f"Ray workers died on jobs {bad.tolist()} (candidates {sorted(set(job_cand[bad].tolist()))}, "
                        f"seeds {seeds[bad].tolist()}) {tries[over[0] if over else held[0]]} times, or {replaced} "
                        f"workers were replaced in this generation; nothing was committed. The last error: {exc}"
                    ) from exc
                queue.extendleft(reversed(held))
                resubmitted += len(held)
                replaced += 1
                self._replace(worker)
                for other in range(len(self._workers)):
                    submit(other)
                continue
            except ray.exceptions.RayTaskError as exc:
                raise self._user_error(exc, f"playing jobs {chunks[chunk].tolist()}") from None
            accepted[worker].append(result)
            submit(worker)
        self.stats.update(
            replaced_workers=replaced,
            resubmitted_chunks=resubmitted,
            replaced_workers_total=self.stats.get("replaced_workers_total", 0) + replaced,
        )

    def _replace(self, worker: int) -> None:
        """Kill a worker for good and start a fresh one at its index."""
        ray = require_ray()
        ray.kill(self._workers[worker], no_restart=True)
        self._workers[worker] = self._spawn()
        try:
            ray.get(self._workers[worker].info.remote(), timeout=self.startup_timeout_s)
        except ray.exceptions.RayError as exc:
            raise WorkerLostError(f"a replacement Ray worker failed to start: {exc}") from exc

    @staticmethod
    def _user_error(exc: Any, doing: str) -> BaseException:
        """The exception a worker raised (bad observations or rewards, NaN actions, an endless episode), with a
        note on where; the same type and text as the local evaluator's."""
        cause = exc.cause if isinstance(getattr(exc, "cause", None), BaseException) else exc
        cause.add_note(f"(raised on a Ray worker {doing}; its VecEnv slots are the worker's own)")
        return cause
