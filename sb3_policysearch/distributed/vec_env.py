"""``RayVecEnv``: an SB3 ``VecEnv`` whose envs live in Ray actors, for any SB3 algorithm (PPO, TRPO, ...) and for the
episodic engine's local evaluator.

Each actor owns a ``DummyVecEnv`` of a contiguous slice of the env functions and forwards the VecEnv calls to it,
so the semantics are those of the concatenated ``DummyVecEnv``s: the float32 reward cast, auto-reset with
``terminal_observation``, ``TimeLimit.truncated``, seeds and options per env at the next ``reset``. A step sends
each actor its slice of the actions at once and waits for all of them. The episodic engine steps only the slots
that play (:meth:`RayVecEnv.step_subset`).

An actor that dies takes its envs' episode state with it; the VecEnv then raises an error naming the slots
(there is no restart: an unseeded auto-reset cannot be replayed).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from sb3_policysearch.common.vec_env import subset_stepper
from sb3_policysearch.distributed._ray import free_cpus, release_session, require_ray, use_session

__all__ = ["RayVecEnv"]


class EnvActor:
    """The actor side: a ``DummyVecEnv`` of some env functions (plain Python; Ray wraps it at spawn time).

    :param env_fns: functions that make the envs.
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]]):
        self.venv = DummyVecEnv(env_fns)
        self._subset = subset_stepper(self.venv)

    def spaces(self) -> tuple[gym.Space, gym.Space, str | None]:
        """The observation and action spaces and the render mode."""
        return self.venv.observation_space, self.venv.action_space, self.venv.render_mode

    def reset(self, seeds: list[int | None], options: list[dict[str, Any]]) -> tuple[VecEnvObs, list[dict[str, Any]]]:
        """Reset every env with its seed and options (``DummyVecEnv.reset``); the observations and reset infos."""
        self.venv._seeds = list(seeds)
        self.venv._options = list(options)
        obs = self.venv.reset()
        return obs, list(self.venv.reset_infos)

    def step(self, actions: np.ndarray) -> VecEnvStepReturn:
        """``DummyVecEnv.step`` with this actor's actions."""
        return self.venv.step(actions)

    def step_subset(self, actions: np.ndarray, indices: list[int]) -> tuple[Any, np.ndarray, np.ndarray, list[dict]]:
        """Step the envs ``indices`` (local) only, with ``DummyVecEnv.step_wait``'s bookkeeping."""
        assert self._subset is not None
        return self._subset(actions, np.asarray(indices, dtype=np.int64))

    def env_method(self, name: str, args: tuple, kwargs: dict[str, Any], indices: list[int]) -> list[Any]:
        """``DummyVecEnv.env_method`` on local indices."""
        return self.venv.env_method(name, *args, indices=indices, **kwargs)

    def get_attr(self, name: str, indices: list[int]) -> list[Any]:
        """``DummyVecEnv.get_attr`` on local indices."""
        return self.venv.get_attr(name, indices=indices)

    def set_attr(self, name: str, value: Any, indices: list[int]) -> None:
        """``DummyVecEnv.set_attr`` on local indices."""
        self.venv.set_attr(name, value, indices=indices)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: list[int]) -> list[bool]:
        """``DummyVecEnv.env_is_wrapped`` on local indices."""
        return self.venv.env_is_wrapped(wrapper_class, indices=indices)

    def get_images(self) -> list[np.ndarray | None]:
        """The envs' ``render()`` images."""
        return list(self.venv.get_images())

    def close(self) -> None:
        """Close the envs."""
        self.venv.close()


def _concat(parts: list[Any]) -> Any:
    """Batches of observations (arrays, or dicts / tuples of arrays) joined along the first axis into fresh,
    writable arrays (what Ray returns is read-only)."""
    first = parts[0]
    if isinstance(first, dict):
        return {k: np.concatenate([p[k] for p in parts]) for k in first}
    if isinstance(first, tuple):
        return tuple(np.concatenate([p[i] for p in parts]) for i in range(len(first)))
    return np.concatenate(parts)


def _writable_info(info: dict[str, Any]) -> dict[str, Any]:
    """An info dict with its terminal observation copied (what Ray returns is read-only)."""
    terminal = info.get("terminal_observation")
    if terminal is not None:
        info = dict(info)
        if isinstance(terminal, dict):
            info["terminal_observation"] = {k: np.array(v) for k, v in terminal.items()}
        else:
            info["terminal_observation"] = np.array(terminal)
    return info


class RayVecEnv(VecEnv):
    """An SB3 VecEnv whose envs run in Ray actors (``envs_per_actor`` envs each, in a ``DummyVecEnv``).

    :param env_fns: functions that make the envs (they must pickle: module-level functions, classes or
        ``functools.partial`` of them).
    :param envs_per_actor: envs per actor.
    :param cpus_per_actor: CPUs Ray reserves per actor.
    :param address: the Ray cluster to join, or None (as for
        :class:`~sb3_policysearch.distributed.RayPopulationEvaluator`).
    :param runtime_env: Ray's ``runtime_env`` for the actors.
    """

    def __init__(
        self,
        env_fns: list[Callable[[], gym.Env]],
        envs_per_actor: int = 1,
        cpus_per_actor: float = 1.0,
        address: str | None = None,
        runtime_env: dict[str, Any] | None = None,
    ):
        ray = require_ray()
        if not env_fns:
            raise ValueError("RayVecEnv needs at least one env function")
        if int(envs_per_actor) < 1 or not float(cpus_per_actor) > 0:
            raise ValueError(
                f"envs_per_actor must be >= 1 and cpus_per_actor > 0, got {envs_per_actor} and {cpus_per_actor}"
            )
        try:
            ray.cloudpickle.dumps(env_fns)
        except Exception as exc:
            raise ValueError(
                f"the env functions cannot be sent to Ray actors, they do not pickle ({type(exc).__name__}: {exc}): "
                "define them at module level and build the env inside (no locks, open files or live envs in a closure)"
            ) from exc
        self.env_fns = list(env_fns)
        self._session = use_session(address, runtime_env, True)
        step = int(envs_per_actor)
        #: the slots of each actor
        self.slices = [range(a, min(a + step, len(env_fns))) for a in range(0, len(env_fns), step)]
        need = len(self.slices) * float(cpus_per_actor)
        available, total = free_cpus(need)
        if available < need:
            self._release()
            raise ValueError(
                f"{len(self.slices)} env actors x {cpus_per_actor} CPUs = {need} CPUs, but the Ray instance has "
                f"{available} free (of {total}): they would wait forever. Pass more envs_per_actor or a fraction of "
                "a CPU "
                "(cpus_per_actor=0.5)"
            )
        actor_class = ray.remote(num_cpus=float(cpus_per_actor), max_restarts=0)(EnvActor)
        self.actors = [actor_class.remote([env_fns[i] for i in s]) for s in self.slices]
        self._slot_actor = np.concatenate([np.full(len(s), k) for k, s in enumerate(self.slices)])
        try:
            spaces = ray.get([actor.spaces.remote() for actor in self.actors])
        except ray.exceptions.RayError as exc:
            self.close()
            raise RuntimeError(f"a RayVecEnv actor failed to build its envs: {exc}") from exc
        observation_space, action_space, render_mode = spaces[0]
        self.render_mode = render_mode
        self._pending: list[Any] | None = None
        super().__init__(len(env_fns), observation_space, action_space)

    # ------------------------------------------------------------------ plumbing
    def _get(self, refs: Any, slots: Iterable[int]) -> Any:
        ray = require_ray()
        try:
            return ray.get(refs)
        except ray.exceptions.RayActorError as exc:
            raise RuntimeError(
                f"a Ray actor of this RayVecEnv died (slots {sorted(slots)[:16]}): its envs' episodes are lost and "
                "cannot be replayed; make a new RayVecEnv"
            ) from exc

    def _groups(self, indices: VecEnvIndices) -> list[tuple[int, list[int], list[int]]]:
        """(actor, its local indices, their positions in the request) for the slots asked for, in actor order."""
        slots = [int(i) for i in self._get_indices(indices)]
        groups: dict[int, tuple[list[int], list[int]]] = {}
        for position, slot in enumerate(slots):
            if not 0 <= slot < self.num_envs:
                raise IndexError(f"slot {slot} is not one of this RayVecEnv's {self.num_envs} slots")
            k = int(self._slot_actor[slot])
            local, positions = groups.setdefault(k, ([], []))
            local.append(slot - self.slices[k].start)
            positions.append(position)
        return [(k, local, positions) for k, (local, positions) in sorted(groups.items())]

    def _slots_of(self, groups: list[tuple[int, list[int], list[int]]]) -> list[int]:
        return [self.slices[k].start + i for k, local, _ in groups for i in local]

    def _release(self) -> None:
        if self._session:
            self._session = False
            release_session()

    # ------------------------------------------------------------------ the VecEnv interface
    def reset(self) -> VecEnvObs:
        refs = [
            actor.reset.remote([self._seeds[i] for i in s], [self._options[i] for i in s])
            for actor, s in zip(self.actors, self.slices, strict=True)
        ]
        answers = self._get(refs, range(self.num_envs))
        self.reset_infos = [dict(info) for _, infos in answers for info in infos]
        self._reset_seeds()
        self._reset_options()
        return _concat([obs for obs, _ in answers])

    def step_async(self, actions: np.ndarray) -> None:
        self._pending = [
            actor.step.remote(actions[s.start : s.stop]) for actor, s in zip(self.actors, self.slices, strict=True)
        ]

    def step_wait(self) -> VecEnvStepReturn:
        assert self._pending is not None, "step_async comes first"
        answers = self._get(self._pending, range(self.num_envs))
        self._pending = None
        obs = _concat([a[0] for a in answers])
        rewards = np.concatenate([a[1] for a in answers])
        dones = np.concatenate([a[2] for a in answers])
        infos = [_writable_info(info) for a in answers for info in a[3]]
        return obs, rewards, dones, infos

    def step_subset(
        self, actions: np.ndarray, indices: Sequence[int] | np.ndarray
    ) -> tuple[VecEnvObs, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step the envs ``indices`` only (what the episodic engine calls: only the playing slots step).

        :param actions: one action per env of the VecEnv (rows not in ``indices`` are ignored).
        :param indices: the envs to step (ascending).
        :return: their observations, rewards, dones and infos, one row each in the order of ``indices``.
        """
        wanted = [int(i) for i in indices]
        if any(a >= b for a, b in itertools.pairwise(wanted)):  # (checked before anything steps)
            raise ValueError(f"step_subset needs ascending slots without repeats, got {wanted[:16]}")
        groups = self._groups(wanted)
        refs = [
            self.actors[k].step_subset.remote(actions[self.slices[k].start : self.slices[k].stop], local)
            for k, local, _ in groups
        ]
        answers = self._get(refs, wanted)
        obs = _concat([a[0] for a in answers])
        rewards = np.concatenate([a[1] for a in answers])
        dones = np.concatenate([a[2] for a in answers])
        infos = [_writable_info(info) for a in answers for info in a[3]]
        return obs, rewards, dones, infos

    def _per_actor(self, indices: VecEnvIndices, method: str, *args: Any) -> list[Any]:
        """Call an actor method on the actors of the slots asked for (their local indices last); one answer per
        slot, in the order asked for."""
        groups = self._groups(indices)
        refs = [getattr(self.actors[k], method).remote(*args, local) for k, local, _ in groups]
        answers = self._get(refs, self._slots_of(groups))
        out: list[Any] = [None] * sum(len(local) for _, local, _ in groups)
        for (_, _, positions), answer in zip(groups, answers, strict=True):
            for position, x in zip(positions, answer or [None] * len(positions), strict=True):
                out[position] = x
        return out

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        return self._per_actor(indices, "env_method", method_name, method_args, method_kwargs)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._per_actor(indices, "get_attr", attr_name)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._per_actor(indices, "set_attr", attr_name, value)

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._per_actor(indices, "env_is_wrapped", wrapper_class)

    def get_images(self) -> Sequence[np.ndarray | None]:
        answers = self._get([actor.get_images.remote() for actor in self.actors], range(self.num_envs))
        return [None if image is None else np.array(image) for answer in answers for image in answer]

    def close(self) -> None:
        """Close the envs, stop the actors (and the Ray instance if this VecEnv started it)."""
        ray = require_ray()
        for actor in self.actors:
            try:
                ray.get(actor.close.remote())
            except ray.exceptions.RayError:
                pass  # (a dead actor has nothing left to close)
            ray.kill(actor, no_restart=True)
        self.actors = []
        self._release()
