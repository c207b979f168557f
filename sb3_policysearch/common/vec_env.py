"""VecEnv helpers of the episodic engine: seeded resets of one slot, and stepping only the slots that play.

Episodic search plays one candidate per env slot and resets slots one by one (each job with its own reset seed).
``reset_slot`` resets one slot through ``env_method`` and passes the observation through the wrappers that only
transform observations per slot without state (SB3's ``VecTransposeImage``, which SB3 adds itself for a
``CnnPolicy`` on channel-last images), so that it looks like what ``VecEnv.reset`` would give.

When a generation's job queue is empty, the slots whose episodes ended have nothing to play: ``subset_stepper``
steps only the slots asked for, on SB3's ``DummyVecEnv`` (each ``venv.envs[i]`` with ``DummyVecEnv``'s
bookkeeping: ``TimeLimit.truncated``, ``terminal_observation``, auto-reset on done) and on
:class:`SubsetSubprocVecEnv`, under any number of ``VecTransposeImage``; other VecEnvs (and wrappers such as
``VecMonitor``, whose statistics span all slots) get None: they step every slot. ``padded_subset_stepper`` is
the plain ``DummyVecEnv``'s (Box observations) subset step with full-size outputs, the engine's fast path: it
writes each stepped slot's row in place, so a step costs no gather or scatter over the slots.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecEnvWrapper, VecTransposeImage
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs
from stable_baselines3.common.vec_env.subproc_vec_env import _stack_obs
from stable_baselines3.common.vec_env.util import dict_to_obs

__all__ = [
    "OBSERVATION_TRANSFORMS",
    "PaddedStep",
    "SubsetStep",
    "SubsetSubprocVecEnv",
    "observation_transforms",
    "padded_subset_stepper",
    "reset_slot",
    "subset_stepper",
]

#: ``step(actions, indices) -> (observations, rewards, dones, infos)`` of the slots ``indices`` only (one row
#: each, in the order of ``indices``); ``actions`` has one row per slot of the VecEnv
SubsetStep = Callable[[np.ndarray, np.ndarray], tuple[VecEnvObs, np.ndarray, np.ndarray, list[dict[str, Any]]]]

#: ``step(actions, indices, obs) -> (observations, rewards, dones, infos, finished, rewards_finite)`` of every
#: slot, only the slots ``indices`` stepped: the others keep their rows of ``obs`` (copied, not changed), reward 0,
#: not done and an empty info; ``finished`` lists the stepped slots whose episode ended, ``rewards_finite`` says
#: whether every reward (as the VecEnv casts it) is finite
PaddedStep = Callable[
    [np.ndarray, np.ndarray, np.ndarray],
    tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]], list[int], bool],
]

#: VecEnv wrappers that transform each slot's observation without state (a slot reset passes through them)
OBSERVATION_TRANSFORMS: tuple[type[VecEnvWrapper], ...] = (VecTransposeImage,)


def observation_transforms(venv: VecEnv) -> list[VecEnvWrapper]:
    """The observation-transforming wrappers of a VecEnv's chain, innermost first (the order they apply in).

    :param venv: the VecEnv (possibly wrapped).
    :return: the ``OBSERVATION_TRANSFORMS`` wrappers found.
    """
    found: list[VecEnvWrapper] = []
    wrapped: Any = venv
    while isinstance(wrapped, VecEnvWrapper):
        if isinstance(wrapped, OBSERVATION_TRANSFORMS):
            found.append(wrapped)
        wrapped = wrapped.venv
    return found[::-1]


def transform_observation(transforms: list[VecEnvWrapper], observation: Any) -> Any:
    """Pass one slot's (or a batch's) observation through the transforming wrappers.

    :param transforms: from :func:`observation_transforms`.
    :param observation: the raw observation (array or dict of arrays).
    :return: what the wrappers would hand on.
    """
    for wrapper in transforms:
        assert isinstance(wrapper, VecTransposeImage)
        observation = wrapper.transpose_observations(observation)
    return observation


def reset_slot(venv: VecEnv, slot: int, seed: int, transforms: list[VecEnvWrapper] | None = None) -> Any:
    """Reset one slot of a VecEnv with a seed and return its first observation, as the wrappers hand it on.

    :param venv: the VecEnv (possibly wrapped).
    :param slot: the slot.
    :param seed: the reset seed.
    :param transforms: the chain's observation transforms (None: found here).
    :return: the slot's first observation (not batched).
    """
    obs, _info = venv.env_method("reset", seed=seed, indices=[slot])[0]
    if transforms is None:
        transforms = observation_transforms(venv)
    return transform_observation(transforms, obs) if transforms else obs


class SubsetSubprocVecEnv(SubprocVecEnv):
    """SB3's ``SubprocVecEnv`` that can also step a subset of its envs (:meth:`step_subset`): the episodic
    engine then steps only the slots whose candidates still play. Everything else is ``SubprocVecEnv``'s.

    :param env_fns: functions that build the envs.
    :param start_method: the multiprocessing start method (see ``SubprocVecEnv``).
    """

    def step_subset(
        self, actions: np.ndarray, indices: Sequence[int] | np.ndarray
    ) -> tuple[VecEnvObs, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        """Step the envs ``indices`` only (the others are left as they are), with the workers' bookkeeping
        (auto-reset on done, ``terminal_observation``).

        :param actions: one action per env of the VecEnv (rows not in ``indices`` are ignored).
        :param indices: the envs to step.
        :return: their observations, rewards, dones and infos, one row each in the order of ``indices``.
        """
        indices = [int(i) for i in indices]
        for i in indices:
            self.remotes[i].send(("step", actions[i]))
        results = [self.remotes[i].recv() for i in indices]
        obs, rews, dones, infos, reset_infos = zip(*results, strict=True)
        if not isinstance(self.reset_infos, list):
            self.reset_infos = list(self.reset_infos)
        for i, reset_info in zip(indices, reset_infos, strict=True):
            self.reset_infos[i] = reset_info
        return _stack_obs(obs, self.observation_space), np.stack(rews), np.stack(dones), list(infos)


def _step_env(venv: DummyVecEnv, i: int, action: np.ndarray) -> tuple[Any, dict[str, Any], bool]:
    """``DummyVecEnv.step_wait``'s bookkeeping for its env ``i``: step it, set ``TimeLimit.truncated``, keep the
    ``terminal_observation`` and reset on done; the reward, done and info go into the VecEnv's buffers.

    :param venv: the DummyVecEnv.
    :param i: the env.
    :param action: its action.
    :return: its next observation (the reset one after a done, not yet in ``buf_obs``), its info and done.
    """
    ob, venv.buf_rews[i], terminated, truncated, info = venv.envs[i].step(action)
    done = venv.buf_dones[i] = terminated or truncated
    info["TimeLimit.truncated"] = truncated and not terminated
    if done:
        info["terminal_observation"] = ob
        ob, venv.reset_infos[i] = venv.envs[i].reset()
    venv.buf_infos[i] = info
    return ob, info, done


def _dummy_subset_step(venv: DummyVecEnv) -> SubsetStep:
    """The subset step of a ``DummyVecEnv``: ``DummyVecEnv.step_wait`` for the envs asked for only, through its
    buffers (so observations and rewards are cast as it casts them). The infos are the envs' own dicts (fresh
    ones each step), not copies."""
    keys, save_obs = venv.keys, venv._save_obs
    buf_rews, buf_dones = venv.buf_rews, venv.buf_dones
    buf_array = venv.buf_obs[None] if keys == [None] else None  # type: ignore[index]

    def step(actions: np.ndarray, indices: np.ndarray) -> tuple[VecEnvObs, np.ndarray, np.ndarray, list[dict]]:
        infos = []
        for i in indices.tolist():
            obs, info, _done = _step_env(venv, i, actions[i])
            if buf_array is not None:
                buf_array[i] = obs
            else:
                save_obs(i, obs)
            infos.append(info)
        if buf_array is not None:
            sub_obs: VecEnvObs = buf_array[indices]
        else:
            sub_obs = dict_to_obs(venv.observation_space, {k: venv.buf_obs[k][indices] for k in keys})
        return sub_obs, buf_rews[indices], buf_dones[indices], infos

    return step


def padded_subset_stepper(venv: VecEnv) -> PaddedStep | None:
    """The subset step of an unwrapped ``DummyVecEnv`` (that class exactly) with a Box observation space, padded to
    every slot, or None for other VecEnvs (use :func:`subset_stepper` there).

    It does what ``DummyVecEnv.step_wait`` does for the slots asked for (``TimeLimit.truncated``,
    ``terminal_observation``, auto-reset on done, its buffers and their casts), but writes each stepped slot's row
    straight into the padded outputs, and checks the rewards and notes the finished slots in its loop over the
    envs: no gather or scatter over the slots, so its fixed cost per VecEnv step is a few array allocations.

    :param venv: the VecEnv.
    :return: the padded step, or None.
    """
    if type(venv) is not DummyVecEnv or venv.keys != [None]:
        return None
    n_envs = venv.num_envs
    buf_array: np.ndarray = venv.buf_obs[None]  # type: ignore[index]
    buf_rews = venv.buf_rews
    isfinite = math.isfinite

    def step(
        actions: np.ndarray, indices: np.ndarray, obs: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]], list[int], bool]:
        new_obs = obs.copy()
        rewards = np.zeros(n_envs, dtype=buf_rews.dtype)
        dones = np.zeros(n_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(n_envs)]
        finished: list[int] = []
        finite = True
        for i in indices.tolist():
            ob, info, done = _step_env(venv, i, actions[i])
            if done:
                finished.append(i)
                dones[i] = True
            infos[i] = info
            buf_array[i] = ob
            new_obs[i] = buf_array[i]
            reward = rewards[i] = buf_rews[i]
            if not isfinite(reward):
                finite = False
        return new_obs, rewards, dones, infos, finished, finite

    return step


def subset_stepper(venv: VecEnv) -> SubsetStep | None:
    """A function that steps only some slots of ``venv``, or None when it cannot (then every slot steps).

    Supported: SB3's ``DummyVecEnv`` (that class exactly: a subclass may step differently) and any VecEnv with a
    ``step_subset(actions, indices)`` method of :meth:`SubsetSubprocVecEnv.step_subset`'s contract (that class,
    ``sb3_policysearch.distributed.RayVecEnv``), each under any number of ``VecTransposeImage`` (whose
    transposition the returned observations and terminal observations get).

    :param venv: the VecEnv (possibly wrapped).
    :return: the subset step, or None.
    """
    transforms: list[VecEnvWrapper] = []
    wrapped: Any = venv
    while isinstance(wrapped, VecEnvWrapper):
        if not isinstance(wrapped, OBSERVATION_TRANSFORMS):
            return None
        transforms.append(wrapped)
        wrapped = wrapped.venv
    transforms.reverse()
    inner: SubsetStep
    if type(wrapped) is DummyVecEnv:
        inner = _dummy_subset_step(wrapped)
    elif callable(getattr(wrapped, "step_subset", None)):  # SubsetSubprocVecEnv, distributed.RayVecEnv
        inner = wrapped.step_subset
    else:
        return None
    if not transforms:
        return inner

    def step(actions: np.ndarray, indices: np.ndarray) -> tuple[VecEnvObs, np.ndarray, np.ndarray, list[dict]]:
        obs, rewards, dones, infos = inner(actions, indices)
        for info in infos:
            if "terminal_observation" in info:
                info["terminal_observation"] = transform_observation(transforms, info["terminal_observation"])
        return transform_observation(transforms, obs), rewards, dones, infos

    return step
