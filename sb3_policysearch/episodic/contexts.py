"""Contexts of the contextual episodic search, ``pi(theta | c) = N(M phi(c), Sigma)``.

What the engine needs to know about contexts, in one place: how a context is read from a batch of observations
(a Dict key, indices of a flat Box observation, or a function), its dimension, whether the search mean ignores
it (``context_features``), how many candidates share one (``candidates_per_context``), what the contextual
optimizer is given, how the default population is rounded, and how ``predict`` acts with the mean for the
context of each observation. :class:`ContextSpec` holds the user's choices; the population evaluation draws
candidates through it (:mod:`sb3_policysearch.episodic.evaluation` asks for a context per candidate and nothing
more).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.utils import is_vectorized_observation

from sb3_policysearch import search
from sb3_policysearch.common.normalization import ObsNormalizer
from sb3_policysearch.episodic.actor import ActorParameters, BatchedActor
from sb3_policysearch.policies.time_indexed import ObservationEntries

__all__ = ["CONTEXT_FEATURES", "Context", "ContextSpec", "batch_of_one", "check_context", "predict_contextual"]

#: the accepted values of ``context_features``
CONTEXT_FEATURES = ("auto", "linear", "quadratic", "constant")

#: the largest context dimension (and, with quadratic features, the largest one those take: ``k (k + 1) / 2``
#: features each)
MAX_CONTEXT_DIM = 1000
MAX_QUADRATIC_CONTEXT_DIM = 100

#: what ``context=...`` takes: a Dict key, indices of a flat Box observation, or a function of the observations
Context = str | list[int] | Callable[[Any], np.ndarray]


def check_context(context: Any) -> Context:
    """``context`` in its stored form (indices as a list of ints, which saves as plain JSON).

    :param context: a Dict key, a sequence of indices into a flat Box observation, or a function from a batch of
        observations to contexts ``(n, k)``.
    :return: the context.
    :raises ValueError: for anything else (an empty or non-integer index list, a number, a class, ...).
    """
    if isinstance(context, type):  # (a checkpoint can name classes; a context is never one to call)
        raise ValueError(f"context must be a function of the observations, not a class ({context.__name__})")
    if isinstance(context, str) or callable(context):
        return context
    if isinstance(context, (list, tuple)) and context:
        if all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) for i in context):
            if len(set(context)) != len(context):
                raise ValueError(f"context indices must be distinct, got {str(list(context))[:80]}")
            if not all(0 <= i < 2**31 for i in context):
                shown = str(list(context))[:80]
                raise ValueError(f"context indices must be entries >= 0 of the observation, got {shown}")
            return [int(i) for i in context]
    raise ValueError(
        f"context must be a Dict observation key (e.g. 'desired_goal'), a non-empty list of indices into a flat "
        f"Box observation (e.g. [57, 58, 59]), or a function of a batch of observations, got {context!r:.80}"
    )


def batch_of_one(observation: Any) -> Any:
    """A single observation as a batch of one (an array gets a leading axis, a dict each of its entries).

    :param observation: one observation (array or dict of arrays).
    :return: the batch.
    """
    if isinstance(observation, dict):
        return {k: np.asarray(v)[None] for k, v in observation.items()}
    return np.asarray(observation)[None]


class ContextSpec:
    """The context choices of a contextual episodic algorithm.

    :param context: the key of a Dict observation, indices into a flat Box observation, or a function from a
        batch of observations to contexts ``(n, k)`` (see :func:`check_context`).
    :param features: ``"auto"``, ``"linear"``, ``"quadratic"`` or ``"constant"`` (see ``EpisodicAlgorithm``'s
        ``context_features``).
    :param candidates_per_context: candidates that share a reset seed and so a context (None: the default).
    :param policy_class: the policy class (its ``context_inputs`` decide ``features="auto"``).
    :param observation_space: the env's observation space.
    """

    def __init__(
        self,
        context: Context,
        features: str,
        candidates_per_context: int | None,
        policy_class: type,
        observation_space: spaces.Space,
    ):
        self.context = check_context(context)
        self._entries: ObservationEntries | None = None
        if isinstance(self.context, list):
            if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
                raise ValueError(
                    f"context={self.context} indexes a flat Box observation, but the observation space is "
                    f"{observation_space}: use a Dict key or a function of the observations"
                )
            self._entries = ObservationEntries(observation_space, self.context, None, "context")
        self.features = features
        self.candidates_per_context = candidates_per_context
        self.policy_class = policy_class
        self.observation_space = observation_space

    def contexts_of(self, observation: Any) -> np.ndarray:
        """The contexts of a batch of (raw) observations.

        :param observation: a batch of observations (array or dict of arrays).
        :return: contexts ``(n, k)``.
        :raises ValueError: when the context key is not an entry of the observations.
        """
        if self._entries is not None:
            return self._entries.read(observation)
        if isinstance(self.context, str):
            if not isinstance(observation, dict) or self.context not in observation:
                raise ValueError(
                    f"context={self.context!r} names no entry of the observations: use a key of the Dict "
                    "observation space or a function"
                )
            value = np.asarray(observation[self.context], dtype=np.float64)
            return value.reshape(value.shape[0], -1)
        assert callable(self.context)
        contexts = np.asarray(self.context(observation), dtype=np.float64)
        return contexts.reshape(contexts.shape[0], -1)

    def context_free_mean(self) -> bool:
        """Whether the contextual search mean ignores the context (``features``; with ``"auto"``: when the policy
        takes the context key as an input itself, as ``GoalErrorPolicy`` does ``desired_goal``).

        :return: True for a mean that is one vector for every context.
        """
        if self.features == "auto":
            return isinstance(self.context, str) and self.context in getattr(self.policy_class, "context_inputs", ())
        return self.features == "constant"

    def group_size(self, population_size: int) -> int:
        """Candidates per context: as given, else the whole generation with a context-free mean (the contexts
        then enter through a value per context only, which needs candidates that share one: the contextual
        form of common random numbers) and 1 otherwise.

        :param population_size: candidates per generation.
        :return: the group size.
        """
        if self.candidates_per_context is not None:
            return self.candidates_per_context
        if self.context_free_mean():
            return int(population_size)
        return 1

    def context_dim(self) -> int:
        """The dimension ``k`` of a context (read from the space for a key, from a sampled observation for a
        function).

        :return: ``k``.
        :raises ValueError: when the context key is not a key of the observation space.
        """
        space = self.observation_space
        if self._entries is not None:
            return self._check_dim(self._entries.size)
        if isinstance(self.context, str):
            if not isinstance(space, spaces.Dict) or self.context not in space.spaces:
                raise ValueError(
                    f"context={self.context!r} is not a key of the observation space {space}: "
                    "use one of its Dict keys or a function of the observations"
                )
            return self._check_dim(int(np.prod(space.spaces[self.context].shape or (1,))))
        return self._check_dim(int(self.contexts_of(batch_of_one(space.sample())).shape[1]))

    def _check_dim(self, k: int) -> int:
        limit = MAX_QUADRATIC_CONTEXT_DIM if self.features == "quadratic" else MAX_CONTEXT_DIM
        if k > limit and not self.context_free_mean():
            raise ValueError(
                f"the context has {k} entries: at most {limit} with context_features={self.features!r} (pick the "
                "entries that vary between episodes)"
            )
        return k

    def n_features(self) -> int:
        """The length of the mean's features ``phi(c)``: 1 with a context-free mean, ``1 + k`` for linear ones,
        ``1 + k + k (k + 1) / 2`` for quadratic ones.

        :return: the feature count.
        """
        if self.context_free_mean():
            return 1
        k = self.context_dim()
        return 1 + k + (k * (k + 1) // 2 if self.features == "quadratic" else 0)

    def optimizer_kwargs(self) -> dict[str, Any]:
        """What the contextual optimizer takes from the context choices: its context dimension, and constant
        features with a context-free mean.

        :return: the arguments.
        """
        out: dict[str, Any] = {"context_dim": self.context_dim()}
        if self.context_free_mean():
            out["features"] = search.constant_context_features
        elif self.features == "quadratic":
            out["features"] = search.quadratic_context_features
        return out

    def default_population(self, default: Callable[[int, int], int], dim: int, n_slots: int) -> tuple[int, int]:
        """The contextual optimizer's default population for a ``dim``-dimensional search, and the multiple it
        is rounded up to (the env slots, and the candidates per context when given).

        :param default: the optimizer class's ``default_population_size(dim, n_features)``.
        :param dim: the search dimension.
        :param n_slots: env slots.
        :return: ``(population, step)``.
        """
        step = n_slots
        if self.candidates_per_context is not None:
            step = int(np.lcm(step, self.candidates_per_context))
        return int(default(dim, self.n_features())), step


def predict_contextual(
    spec: ContextSpec,
    observation: Any,
    observation_space: spaces.Space,
    actor: ActorParameters,
    actors: dict[int, BatchedActor],
    contextual_search: Any,
    normalizer: ObsNormalizer | None,
    state: tuple[np.ndarray, ...] | None = None,
    episode_start: np.ndarray | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Act with the contextual search mean ``M phi(c)`` for the context ``c`` of each observation's episode.

    As in training, the context is the one of the episode's *first* observation: it is read when an episode
    starts (``episode_start``, or no ``state``) and held in the returned state until the next start, so an
    index context that changes within the episode (an object's offset from the gripper) does not move the
    parameters mid-episode. ``evaluate_policy``, ``EvalCallback`` and ``enjoy`` pass the state back (SB3's
    recurrent contract); a caller that passes no state gets the context of every observation it gives.

    :param spec: the context choices.
    :param observation: one observation or a batch.
    :param observation_space: the env's observation space (to tell one from a batch).
    :param actor: the actor whose parameters the batched actors take.
    :param actors: batched actors by batch size (a cache, filled here).
    :param contextual_search: the contextual optimizer (its ``mean_for(contexts)``).
    :param normalizer: the observation normaliser, or None.
    :param state: the state the last call returned (the held contexts last; before them a time-indexed
        policy's rows), or None.
    :param episode_start: per observation, whether its episode starts with it.
    :return: the action(s), one per observation, and the state.
    :raises ValueError: for a state that is not the one this model returned.
    """
    vectorized = is_vectorized_observation(observation, observation_space)
    if not vectorized:
        observation = batch_of_one(observation)
    n = len(next(iter(observation.values()))) if isinstance(observation, dict) else len(observation)
    batched = actors.get(n)
    if batched is None:
        batched = actors[n] = BatchedActor(actor, n)
    contexts = spec.contexts_of(observation)
    n_state = 2 if batched.stateful is not None else 1
    if state is not None:
        if not isinstance(state, tuple) or len(state) != n_state:
            raise ValueError(
                f"state must be the tuple this model's predict returned ({n_state} arrays), got "
                f"{type(state).__name__}: pass state=None at the start of the episodes"
            )
        held = np.array(state[-1], dtype=np.float64)
        if held.shape != contexts.shape or not np.all(np.isfinite(held)):
            raise ValueError(
                f"the state's held contexts have shape {held.shape}, the observations' {contexts.shape} (or are "
                "not finite): pass the state predict returned for these observations, or state=None"
            )
        starts = np.ones(n, dtype=bool) if episode_start is None else np.asarray(episode_start, dtype=bool)
        starts = np.broadcast_to(starts.reshape(-1), (n,))
        held[starts] = contexts[starts]
        contexts = held
    batched.set_all(contextual_search.mean_for(contexts))
    policy_obs = observation if normalizer is None else normalizer.normalize(observation)
    if batched.stateful is not None:
        actions, rows = batched.act_with_state(policy_obs, None if state is None else state[0], episode_start)
        new_state: tuple[np.ndarray, ...] = (rows, contexts)
    else:
        actions, new_state = batched.act(policy_obs), (contexts,)
    return (actions if vectorized else actions[0]), new_state
