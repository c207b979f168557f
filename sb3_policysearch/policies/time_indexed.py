"""Time-indexed policies: the action depends on the step within the episode.

Movement primitives (:class:`~sb3_policysearch.policies.dmp.DMPPolicy`,
:class:`~sb3_policysearch.policies.promp.ProMPPolicy`) and the time-varying linear-Gaussian policy of MOTO act on
``t``, the number of steps since the episode began, and on what they read at the episode's first observation (a
movement starts where the robot is). One mechanism serves every caller:

- the policy's state is one float64 row per env, ``state[:, 0] = t`` followed by whatever the policy keeps
  (a DMP's start, position and velocity); :meth:`TimeIndexedPolicy.initial_state` makes the rows of new episodes
  from their first observations, :meth:`TimeIndexedPolicy.step` computes the outputs and advances the rows;
- both take the searched parameters as a dict of numpy arrays with a leading axis, one row per env (the episodic
  engine's batched forward, where each slot plays its own candidate) or a single row broadcast to every env
  (:meth:`TimeIndexedPolicy.numpy_params`, the policy's own parameters);
- :meth:`TimeIndexedPolicy.predict` follows SB3's recurrent contract ``predict(obs, state, episode_start)
  -> (actions, state)``, so ``evaluate_policy``, ``EvalCallback`` and the zoo's ``enjoy`` (which pass the state
  back and flag the episodes that start) work unchanged. A call without ``state`` starts every env's episode.

The same code computes the engine's batched actions and ``predict``'s, so the two agree step by step.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.common.utils import is_vectorized_observation

from sb3_policysearch.policies.actor_spec import ActorSpec

__all__ = ["MAX_HORIZON", "ObservationEntries", "TimeIndexedPolicy", "check_int", "check_number", "with_horizon"]

#: the longest episode a time-indexed policy is built for (a bound on values read from checkpoints)
MAX_HORIZON = 10**9

Obs = np.ndarray | dict[str, np.ndarray]
Params = dict[str, np.ndarray]


def check_int(value: Any, what: str, low: int, high: int) -> int:
    """An integer argument in ``[low, high]`` (bools, floats and strings refused rather than coerced).

    :param value: the value.
    :param what: its name, for the error.
    :param low: the smallest value.
    :param high: the largest value.
    :return: it as an int.
    :raises ValueError: otherwise.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= int(value) <= high:
        raise ValueError(f"{what} must be an integer in [{low}, {high}], got {str(value)[:80]!r}")
    return int(value)


def check_number(value: Any, what: str, low: float = -np.inf, high: float = np.inf, open_low: bool = False) -> float:
    """A finite real argument in ``[low, high]`` (``(low, high]`` with ``open_low``); bools and strings refused.

    :param value: the value.
    :param what: its name, for the error.
    :param low: the smallest value.
    :param high: the largest value.
    :param open_low: exclude ``low`` itself.
    :return: it as a float.
    :raises ValueError: otherwise.
    """
    number = isinstance(value, (int, float, np.number)) and not isinstance(value, bool)
    inside = number and bool(np.isfinite(value)) and (low < value if open_low else low <= value) and value <= high
    if not inside:
        bounds = f"{'(' if open_low else '['}{low:g}, {high:g}]"
        raise ValueError(f"{what} must be a finite number in {bounds}, got {str(value)[:80]!r}")
    return float(value)


def with_horizon(policy_kwargs: dict[str, Any], horizon: int | None, policy_name: str) -> dict[str, Any]:
    """The keyword arguments of a time-indexed policy with ``horizon`` set to the episode length, unless given.

    :param policy_kwargs: the caller's policy keyword arguments (not changed).
    :param horizon: the episode length (the algorithm's ``max_episode_steps`` or the env's time limit), or None.
    :param policy_name: the policy, for the error.
    :return: the keyword arguments (a new dict where ``horizon`` is added).
    :raises ValueError: when neither gives the episode length.
    """
    if policy_kwargs.get("horizon") is not None:
        return policy_kwargs
    if horizon is None:
        raise ValueError(
            f"{policy_name} needs the episode length: the env has no time limit, so pass "
            "policy_kwargs=dict(horizon=...) or max_episode_steps=..."
        )
    return {**policy_kwargs, "horizon": int(horizon)}


class ObservationEntries:
    """Entries of a (batched) observation: ``indices`` of the flattened ``key`` entry of a Dict observation, or
    of the flattened observation itself (``key=None``).

    :param observation_space: the observation space (Box, or Dict of Boxes).
    :param indices: the entries, in order.
    :param key: the Dict key (required for a Dict space, None for a Box).
    :param what: what the entries are, for error messages (e.g. ``"position_indices"``).
    :raises ValueError: for a key that is not in the space, indices out of range, or a space that is neither.
    """

    def __init__(self, observation_space: spaces.Space, indices: list[int], key: str | None, what: str):
        if isinstance(observation_space, spaces.Dict):
            if key is None or key not in observation_space.spaces:
                raise ValueError(
                    f"{what} needs the key of a Dict observation entry ({sorted(observation_space.spaces)}), got "
                    f"{key!r}: pass position_key=..."
                )
            space = observation_space.spaces[key]
        else:
            if key is not None:
                raise ValueError(
                    f"position_key={key!r} names a Dict entry, but the observation space is {observation_space}"
                )
            space = observation_space
        if not isinstance(space, spaces.Box):
            raise ValueError(f"{what} must index a Box observation, got {space}")
        size = int(np.prod(space.shape or (1,)))
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        if idx.size == 0 or idx.min() < 0 or idx.max() >= size:
            where = "" if key is None else f" entry {key!r}"
            raise ValueError(
                f"{what}={str(list(indices))[:80]} must be indices in [0, {size}) of the observation{where}"
            )
        self.key = key
        self.indices = idx
        self.size = int(idx.size)

    def read(self, obs: Obs) -> np.ndarray:
        """The entries of a batch of observations.

        :param obs: observations with a leading batch axis.
        :return: ``(n, len(indices))`` float64.
        """
        value = obs[self.key] if isinstance(obs, dict) and self.key is not None else obs
        value = np.asarray(value, dtype=np.float64)
        return value.reshape(value.shape[0], -1)[:, self.indices]


class TimeIndexedPolicy(BasePolicy):
    """Base class of policies that act on the step within the episode (see the module docstring).

    A subclass sets :attr:`state_dim` and implements :meth:`initial_state` and :meth:`step` in numpy, batched over
    rows, for parameters given as :data:`Params` (name -> array with a leading axis of 1 or ``n``).

    :param observation_space: the observation space.
    :param action_space: the action space (Box).
    :param horizon: the episode length the policy is built for, in env steps (the episodic algorithms pass the
        env's time limit when it is not given).
    """

    #: the episodic engine hands it raw observations (its laws read positions in the env's units)
    needs_raw_observations: ClassVar[bool] = True
    #: length of a state row (``state[:, 0]`` is the step ``t``)
    state_dim: int = 1

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, horizon: int):
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"{type(self).__name__} needs a Box action space, got {action_space}")
        if horizon is None:
            raise ValueError(
                f"{type(self).__name__} needs horizon (the episode length in steps): pass "
                "policy_kwargs=dict(horizon=...) or give the env a time limit (gym.make(..., max_episode_steps=N))"
            )
        horizon = check_int(horizon, "horizon (the episode length in steps)", 1, MAX_HORIZON)
        super().__init__(observation_space, action_space, squash_output=False)
        self.horizon = horizon
        self.action_dim = int(np.prod(action_space.shape or (1,)))
        self._low = action_space.low.reshape(-1).astype(np.float64)
        self._high = action_space.high.reshape(-1).astype(np.float64)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("normalize_images", None)  # (no image inputs: not an argument)
        data.update(horizon=self.horizon)
        return data

    # ------------------------------------------------------------------ what subclasses implement
    def initial_state(self, obs: Obs, params: Params) -> np.ndarray:
        """The state rows of episodes that start with observations ``obs``.

        :param obs: first observations, a batch of ``n``.
        :param params: the parameters (leading axis 1 or ``n``).
        :return: ``(n, state_dim)`` with ``t = 0`` in column 0.
        """
        raise NotImplementedError

    def step(self, obs: Obs, state: np.ndarray, params: Params) -> np.ndarray:
        """The outputs for observations ``obs`` at the states' steps; advances ``state`` in place (``t += 1``).

        :param obs: observations, a batch of ``n``.
        :param state: ``(n, state_dim)``, changed in place.
        :param params: the parameters (leading axis 1 or ``n``).
        :return: outputs ``(n, action_dim)`` before clipping to the action bounds.
        """
        raise NotImplementedError

    def explore(self, outputs: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """The actions ``predict(..., deterministic=False)`` takes: the outputs themselves for a deterministic
        policy; a stochastic one (MOTO's) draws around them.

        :param outputs: ``(n, action_dim)`` outputs of :meth:`step`.
        :param steps: ``(n,)`` the steps they were computed at.
        :return: ``(n, action_dim)``.
        """
        return outputs

    def parameter_activations(self, steps: int) -> np.ndarray | None:
        """How much each searched parameter acts at each step (PI2's per-basis update), or None: every parameter
        at every step.

        :param steps: the steps ``0 .. steps-1``.
        :return: ``(dim, steps)`` in the order of the searched vector (``named_parameters``), or None.
        """
        return None

    # ------------------------------------------------------------------ shared
    def numpy_params(self) -> Params:
        """The policy's own searched parameters, each with a leading axis of 1.

        :return: name -> array ``(1, *shape)`` (float64).
        """
        return {name: p.detach().cpu().double().numpy()[None] for name, p in self.named_parameters()}

    def clip_actions(self, outputs: np.ndarray) -> np.ndarray:
        """Outputs clipped to the action bounds, shaped as actions.

        :param outputs: ``(n, action_dim)``.
        :return: ``(n, *action_shape)``.
        """
        return np.clip(outputs, self._low, self._high).reshape((-1, *(self.action_space.shape or ())))

    def episodic_actor(self) -> ActorSpec:
        """The actor for episodic search: every parameter of the policy, run by :meth:`step`.

        :return: the spec (``stateful`` set: the engine's batched forward keeps one state row per slot).
        """
        return ActorSpec(modules=[self], forward=_no_torch_forward, stateful=self)

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Actions and the next state, as SB3's recurrent policies give them.

        :param observation: one observation or a batch.
        :param state: the state this method returned last (one row per env), or None to start every episode.
        :param episode_start: per env, whether its episode starts with this observation (its row is made anew).
        :param deterministic: the mean action (False: :meth:`explore` draws one; deterministic policies ignore it).
        :return: the actions and ``(state,)``.
        :raises ValueError: for observations that do not fit the observation space, a state whose shape does not
            fit them, or NaN actions (from NaN observations or a NaN state).
        """
        try:
            vectorized = is_vectorized_observation(observation, self.observation_space)  # type: ignore[arg-type]
        except (ValueError, KeyError, AssertionError, IndexError) as exc:
            raise ValueError(
                f"{type(self).__name__}.predict: the observation does not fit the observation space "
                f"{self.observation_space}: {exc}"
            ) from exc
        obs: Any
        if vectorized:
            obs = (
                {k: np.asarray(v) for k, v in observation.items()}
                if isinstance(observation, dict)
                else np.asarray(observation)
            )
        elif isinstance(observation, dict):
            obs = {k: np.asarray(v)[None] for k, v in observation.items()}
        else:
            obs = np.asarray(observation)[None]
        arrays = list(obs.values()) if isinstance(obs, dict) else [obs]
        if any(a.dtype.kind not in "biuf" for a in arrays):
            raise ValueError(f"{type(self).__name__}.predict takes numeric observations, got {arrays[0].dtype}")
        n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
        if n == 0:
            raise ValueError(f"{type(self).__name__}.predict got an empty batch of observations")
        if state is not None and (not isinstance(state, tuple) or len(state) != 1):
            raise ValueError(
                f"{type(self).__name__}.predict takes the state its last call returned (a tuple of one array), or "
                f"state=None to start episodes; got {type(state).__name__}"
            )
        params = self.numpy_params()
        rows = self.advance(obs, None if state is None else state[0], episode_start, params, n)
        steps = rows[:, 0].copy()
        outputs = self.step(obs, rows, params)
        if not deterministic:
            outputs = self.explore(outputs, steps)
        if np.isnan(outputs).any():
            raise ValueError(
                f"{type(self).__name__}.predict computed NaN actions: the observations, the state or the parameters "
                "hold NaN or overflow"
            )
        actions = self.clip_actions(outputs)
        return (actions if vectorized else actions[0]), (rows,)

    def advance(
        self, obs: Obs, state: np.ndarray | None, episode_start: np.ndarray | None, params: Params, n: int
    ) -> np.ndarray:
        """A copy of the state rows with the rows of starting episodes made anew.

        :param obs: the observations (a batch of ``n``).
        :param state: the previous state ``(n, state_dim)``, or None (every episode starts).
        :param episode_start: per row, whether its episode starts (None: none, unless ``state`` is None).
        :param params: the parameters.
        :param n: the batch size.
        :return: the state rows to step from.
        """
        if state is None:
            return self.initial_state(obs, params)
        rows = np.array(state, dtype=np.float64, copy=True)
        if rows.shape != (n, self.state_dim):
            raise ValueError(
                f"{type(self).__name__}.predict got a state of shape {rows.shape} for {n} observations; it takes "
                f"the state its last call returned, shape ({n}, {self.state_dim}), or state=None to start episodes"
            )
        steps = rows[:, 0]
        if not (
            np.all(np.isfinite(rows)) and np.all((steps >= 0) & (steps <= MAX_HORIZON) & (steps == np.round(steps)))
        ):
            raise ValueError(
                f"{type(self).__name__}.predict got a state with NaN or inf, or steps that are not whole numbers in "
                f"[0, {MAX_HORIZON:g}]: pass the state its last call returned, or state=None to start episodes"
            )
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool).reshape(-1)
            if starts.shape != (n,):
                raise ValueError(f"episode_start has shape {starts.shape}, expected ({n},)")
            self.restart_rows(obs, rows, starts, params)
        return rows

    def restart_rows(self, obs: Obs, rows: np.ndarray, starts: np.ndarray, params: Params) -> None:
        """Make the rows of the episodes that start anew from their first observations, in place.

        :param obs: the observations (a batch of ``n``).
        :param rows: the state rows ``(n, state_dim)``, changed in place.
        :param starts: ``(n,)`` bools: which episodes start.
        :param params: the parameters (leading axis 1 or ``n``).
        """
        if starts.any():
            sub_obs = {k: v[starts] for k, v in obs.items()} if isinstance(obs, dict) else obs[starts]
            sub_params = {k: (v if v.shape[0] == 1 else v[starts]) for k, v in params.items()}
            rows[starts] = self.initial_state(sub_obs, sub_params)

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        """Not available: the action depends on the step within the episode.

        :param obs: unused.
        :param deterministic: unused.
        :raises TypeError: always.
        """
        raise TypeError(self._stateless_call_error())

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        raise TypeError(self._stateless_call_error())

    def _stateless_call_error(self) -> str:
        return (
            f"{type(self).__name__} acts on the step within the episode: call predict(obs, state, episode_start) "
            "(as for recurrent policies) rather than the policy's forward"
        )


def _no_torch_forward(policy: Any, obs: Any) -> th.Tensor:
    raise TypeError("a time-indexed policy runs through its numpy step(), not a torch forward")
