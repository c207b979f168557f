"""The searched parameters of an SB3 policy, and the batched population forward pass.

:class:`ActorParameters` maps a flat search vector to the actor of a policy (everything that shapes the
deterministic action; never a value head or a log-std). :class:`BatchedActor` holds one vector per VecEnv slot
and computes all slots' actions in one pass: with numpy batched matmuls when the actor is a chain of linear
layers and elementwise activations over flattened observations, otherwise with
``torch.func.vmap(functional_call)`` over the per-slot parameters. There is never a Python loop over candidates.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor
from torch import nn
from torch.func import functional_call, vmap

from sb3_policysearch.policies.actor_spec import ActorSpec
from sb3_policysearch.policies.linear import LinearPolicy

__all__ = ["ActorParameters", "ActorSpec", "BatchedActor", "NonFiniteActionError", "actor_spec"]

Obs = np.ndarray | dict[str, np.ndarray]

_NUMPY_ACTIVATIONS: dict[type[nn.Module], Callable[[Any], Callable[[np.ndarray], np.ndarray]]] = {
    # the module -> its elementwise function in numpy (torch's definitions)
    nn.Identity: lambda m: lambda x: x,
    nn.Tanh: lambda m: np.tanh,
    nn.ReLU: lambda m: lambda x: np.maximum(x, 0.0),
    nn.Sigmoid: lambda m: lambda x: 1.0 / (1.0 + np.exp(-x)),
    nn.ELU: lambda m: lambda x: np.where(x > 0, x, np.float32(m.alpha) * np.expm1(np.minimum(x, 0.0))),
    nn.LeakyReLU: lambda m: lambda x: np.where(x >= 0, x, np.float32(m.negative_slope) * x),
    nn.SiLU: lambda m: lambda x: x / (1.0 + np.exp(-x)),
    nn.ReLU6: lambda m: lambda x: np.clip(x, 0.0, 6.0),
}


class NonFiniteActionError(ValueError):
    """The batched actor computed NaN actions (Box: after clipping, which maps inf to the bounds but lets NaN
    through; Discrete: NaN logits, whose argmax is meaningless).

    :param slots: the slots whose actions are NaN.
    """

    def __init__(self, slots: list[int]):
        self.slots = slots
        super().__init__(
            f"the actor produced NaN actions in VecEnv slots {slots[:10]}: their parameters or observations "
            "overflow the policy"
        )


def actor_spec(policy: BasePolicy) -> ActorSpec:
    """The actor of a policy: our :class:`LinearPolicy`, any SB3 ``ActorCriticPolicy`` (Mlp, Cnn, MultiInput
    and subclasses), or any policy that defines ``episodic_actor() -> ActorSpec``.

    :param policy: the policy.
    :return: its actor spec.
    :raises ValueError: for other policy classes.
    """
    custom = getattr(policy, "episodic_actor", None)
    if callable(custom):
        spec = custom()
        if not isinstance(spec, ActorSpec):
            raise TypeError(f"{type(policy).__name__}.episodic_actor() must return an ActorSpec")
        return spec
    if isinstance(policy, LinearPolicy):
        return ActorSpec(
            modules=[policy.features_extractor, policy.action_net],
            forward=lambda p, obs: p.action_params(obs),
            extractor=policy.features_extractor,
            chain=[policy.action_net],
        )
    if isinstance(policy, ActorCriticPolicy):
        if policy.use_sde:
            raise ValueError("episodic search needs a deterministic actor: create the policy with use_sde=False")
        fe = policy.pi_features_extractor
        return ActorSpec(
            modules=[fe, policy.mlp_extractor.policy_net, policy.action_net],
            forward=lambda p, obs: p.action_net(
                p.mlp_extractor.forward_actor(p.extract_features(obs, p.pi_features_extractor))
            ),
            extractor=fe,
            chain=[*policy.mlp_extractor.policy_net, policy.action_net],
        )
    raise ValueError(
        f"policy class {type(policy).__name__} is not supported by episodic search: use 'LinearPolicy', an SB3 "
        "ActorCriticPolicy ('MlpPolicy', 'CnnPolicy', 'MultiInputPolicy') or a subclass, or give the policy a "
        "method episodic_actor() returning an ActorSpec"
    )


class ActorParameters:
    """A flat view of the searched parameters of a policy.

    :param policy: the policy.
    """

    def __init__(self, policy: BasePolicy):
        self.policy = policy
        self.spec = actor_spec(policy)
        wanted = {id(p) for m in self.spec.modules for p in m.parameters()}
        self.named: list[tuple[str, nn.Parameter]] = [
            (name, p) for name, p in policy.named_parameters() if id(p) in wanted
        ]
        if not self.named:
            raise ValueError(f"{type(policy).__name__} has no actor parameters to search")
        self.shapes = [tuple(p.shape) for _, p in self.named]
        self.sizes = [int(np.prod(s)) for s in self.shapes]
        self.dim = int(sum(self.sizes))

    @property
    def names(self) -> list[str]:
        """Names of the searched parameters, in vector order."""
        return [n for n, _ in self.named]

    def get_vector(self) -> np.ndarray:
        """The current actor parameters as one float64 vector.

        :return: vector ``(dim,)``.
        """
        return np.concatenate([p.detach().cpu().double().reshape(-1).numpy() for _, p in self.named])

    def check_vector(self, vector: np.ndarray) -> np.ndarray:
        """Validate a search vector.

        :param vector: candidate vector.
        :return: it as a float64 array of shape ``(dim,)``.
        :raises ValueError: on a wrong length or non-finite entries.
        """
        v = np.asarray(vector, dtype=np.float64)
        if v.ndim != 1 or v.shape[0] != self.dim:
            raise ValueError(
                f"search vector has shape {v.shape} but the actor of {type(self.policy).__name__} has {self.dim} "
                f"parameters ({', '.join(self.names)}): pass a vector of length {self.dim}"
            )
        if not np.all(np.isfinite(v)):
            raise ValueError("search vector contains NaN or inf")
        return v

    def set_vector(self, vector: np.ndarray) -> None:
        """Write a search vector into the policy's actor parameters.

        :param vector: vector ``(dim,)``.
        """
        v = self.check_vector(vector)
        offset = 0
        with th.no_grad():
            for (_, p), size, shape in zip(self.named, self.sizes, self.shapes, strict=True):
                p.copy_(th.as_tensor(v[offset : offset + size].reshape(shape), dtype=p.dtype, device=p.device))
                offset += size


def _fast_features(extractor: nn.Module | None, space: spaces.Space) -> Callable[[Obs], np.ndarray] | None:
    """A numpy version of a parameter-free flattening extractor over non-image Box spaces, or None."""
    if extractor is None or any(True for _ in extractor.parameters()):
        return None
    if isinstance(extractor, FlattenExtractor) and isinstance(space, spaces.Box) and not is_image_space(space):
        return lambda obs: np.asarray(obs, dtype=np.float32).reshape(len(obs), -1)
    if isinstance(extractor, CombinedExtractor) and isinstance(space, spaces.Dict):
        keys = list(extractor.extractors.keys())
        for key in keys:
            sub = space.spaces[key]
            if not isinstance(sub, spaces.Box) or is_image_space(sub):
                return None
            if not isinstance(extractor.extractors[key], nn.Flatten):
                return None

        def features(obs: Obs) -> np.ndarray:
            assert isinstance(obs, dict)
            n = len(obs[keys[0]])
            return np.concatenate([np.asarray(obs[k], dtype=np.float32).reshape(n, -1) for k in keys], axis=1)

        return features
    return None


class _ActorModule(nn.Module):
    """Wraps a policy so that ``functional_call`` runs its actor forward (parameter names get ``policy.``)."""

    def __init__(self, policy: BasePolicy, forward: Callable[[Any, Any], th.Tensor]):
        super().__init__()
        self.policy = policy
        self._actor_forward = forward

    def forward(self, obs: Any) -> th.Tensor:
        return self._actor_forward(self.policy, obs)


class BatchedActor:
    """Per-slot actor parameters and the batched forward pass of all slots.

    :param params: the actor parameters of the policy.
    :param n_slots: number of VecEnv slots (one candidate each).
    """

    def __init__(self, params: ActorParameters, n_slots: int):
        self.params = params
        self.policy = params.policy
        self.n_slots = int(n_slots)
        self.action_space = self.policy.action_space
        # numpy storage shared with torch: writing a slot updates both paths
        self.flat = np.zeros((self.n_slots, params.dim), dtype=np.float32)
        self._views: list[np.ndarray] = []
        offset = 0
        for size, shape in zip(params.sizes, params.shapes, strict=True):
            self._views.append(self.flat[:, offset : offset + size].reshape(self.n_slots, *shape))
            offset += size
        for view in self._views:  # reshape of a column slice must stay a view
            assert np.shares_memory(view, self.flat)
        #: a time-indexed policy (its numpy ``step`` on per-slot parameters and one state row per slot), or None
        self.stateful = params.spec.stateful
        self._named_views = {name: view for name, view in zip(params.names, self._views, strict=True)}
        #: the state rows of a time-indexed policy (None until the first step)
        self.state: np.ndarray | None = None
        self._starting = np.zeros(self.n_slots, dtype=bool)
        self._layers = None if self.stateful is not None else self._fast_layers()
        self._features = params.spec.numpy_features or _fast_features(
            params.spec.extractor, self.policy.observation_space
        )
        self.uses_fast_path = self._layers is not None and self._features is not None
        self._discrete = isinstance(self.action_space, spaces.Discrete)
        self._action_shape = (self.n_slots, *(self.action_space.shape or ()))
        if isinstance(self.action_space, spaces.Box):
            self._low = self.action_space.low.astype(np.float32)
            self._high = self.action_space.high.astype(np.float32)
        self._vmapped = None if self.uses_fast_path or self.stateful is not None else self._build_vmap()

    def set_slot(self, slot: int, vector: np.ndarray) -> None:
        """Give slot ``slot`` the parameters ``vector``.

        :param slot: slot index.
        :param vector: search vector ``(dim,)``.
        """
        self.flat[slot] = vector

    def set_all(self, vectors: np.ndarray) -> None:
        """Give every slot its own vector.

        :param vectors: ``(n_slots, dim)``.
        """
        self.flat[:] = vectors

    def begin_episode(self, slot: int) -> None:
        """Slot ``slot`` starts an episode with its next observation (a time-indexed policy makes its state row
        anew from it; other policies keep no state).

        :param slot: slot index.
        """
        self._starting[slot] = True

    def _slot_params(self) -> dict[str, np.ndarray]:
        return {name: view.astype(np.float64) for name, view in self._named_views.items()}

    def _forward_stateful(self, obs: Obs) -> np.ndarray:
        params = self._slot_params()
        if self.state is None:
            self.state = self.stateful.initial_state(obs, params)
        else:  # the engine's own rows: made anew in place where a slot began an episode (no copy, no checks)
            self.stateful.restart_rows(obs, self.state, self._starting, params)
        self._starting[:] = False
        return self.stateful.step(obs, self.state, params)

    def act_with_state(
        self, obs: Obs, state: np.ndarray | None, episode_start: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`act` for a time-indexed policy with the state passed in and out (SB3's recurrent ``predict``
        contract), instead of the rows this actor keeps for the episodic engine.

        :param obs: one observation per slot.
        :param state: the state rows the last call returned, or None (every slot's episode starts).
        :param episode_start: per slot, whether its episode starts with this observation.
        :return: the actions and the new state rows.
        """
        assert self.stateful is not None, "act_with_state is for time-indexed policies"
        params = self._slot_params()
        rows = self.stateful.advance(obs, state, episode_start, params, self.n_slots)
        actions = self._finish(self.stateful.step(obs, rows, params))
        return actions, rows

    # ------------------------------------------------------------------ fast path
    def _fast_layers(self) -> list[tuple[str, Any]] | None:
        chain = self.params.spec.chain
        if chain is None:
            return None
        by_id = {id(p): i for i, (_, p) in enumerate(self.params.named)}
        layers: list[tuple[str, Any]] = []
        for module in chain:
            if isinstance(module, nn.Linear):
                if id(module.weight) not in by_id or module.bias is None or id(module.bias) not in by_id:
                    return None
                layers.append(("linear", (self._views[by_id[id(module.weight)]], self._views[by_id[id(module.bias)]])))
            elif type(module) in _NUMPY_ACTIVATIONS:
                layers.append(("act", _NUMPY_ACTIVATIONS[type(module)](module)))
            else:
                return None
        searched_in_chain = sum(2 for kind, _ in layers if kind == "linear")
        if searched_in_chain != len(self.params.named):
            return None  # some searched parameters live outside the chain
        return layers

    def _forward_fast(self, obs: Obs) -> np.ndarray:
        assert self._features is not None and self._layers is not None
        x = self._features(obs)
        for kind, op in self._layers:
            if kind == "linear":
                weight, bias = op
                x = np.matmul(weight, x[:, :, None])[:, :, 0] + bias
            else:
                x = op(x)
        return x

    # ------------------------------------------------------------------ generic path
    def _build_vmap(self) -> Callable[[dict[str, th.Tensor], Any], th.Tensor]:
        module = _ActorModule(self.policy, self.params.spec.forward)

        def single(p: dict[str, th.Tensor], obs: Any) -> th.Tensor:
            batched = th.utils._pytree.tree_map(lambda t: t.unsqueeze(0), obs)
            return functional_call(module, p, (batched,), strict=False, tie_weights=False)[0]

        return vmap(single)

    def _forward_torch(self, obs: Obs) -> np.ndarray:
        obs_t, _ = self.policy.obs_to_tensor(obs)
        # one name per parameter: a module shared under several names (SB3's features extractor is
        # features_extractor, pi_ and vf_features_extractor at once) is one object, swapped once
        tensors = {
            "policy." + name: th.from_numpy(view).to(device=p.device, dtype=p.dtype)
            for (name, p), view in zip(self.params.named, self._views, strict=True)
        }
        assert self._vmapped is not None
        with th.no_grad():
            out = self._vmapped(tensors, obs_t)
        return out.reshape(self.n_slots, -1).cpu().numpy()

    # ------------------------------------------------------------------ actions
    def outputs(self, obs: Obs) -> np.ndarray:
        """Raw actor outputs of every slot (Box: action means, Discrete: logits), before clipping / argmax.

        :param obs: one observation per slot, as the VecEnv returns them.
        :return: ``(n_slots, n_out)``.
        """
        if self.stateful is not None:
            return self._forward_stateful(obs)
        return self._forward_fast(obs) if self.uses_fast_path else self._forward_torch(obs)

    def act(self, obs: Obs) -> np.ndarray:
        """Actions of every slot for the VecEnv.

        :param obs: one observation per slot.
        :return: actions ``(n_slots, *action_shape)`` (Box, clipped to the bounds) or ``(n_slots,)`` (Discrete).
        :raises NonFiniteActionError: when some slot's action is NaN (one ``np.isnan`` over the batch per call), so
            that no NaN reaches the env (``np.clip`` lets NaN through).
        """
        return self._finish(self.outputs(obs))

    def _finish(self, out: np.ndarray) -> np.ndarray:
        """Raw outputs to actions (clipped Box actions, or the argmax of Discrete logits), NaN checked."""
        if self._discrete:
            self._check_nan(out)
            return out.argmax(axis=1)
        actions = out.reshape(self._action_shape)
        np.maximum(actions, self._low, out=actions)
        np.minimum(actions, self._high, out=actions)
        self._check_nan(actions)
        return actions

    def _check_nan(self, values: np.ndarray) -> None:
        # the ufunc reduction itself (ndarray.any() adds a Python-level wrapper, a fixed cost paid every step)
        if bool(np.logical_or.reduce(np.isnan(values), axis=None)):
            rows = np.isnan(values.reshape(values.shape[0], -1)).any(axis=1)
            raise NonFiniteActionError(np.flatnonzero(rows).tolist())
