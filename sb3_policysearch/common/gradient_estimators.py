"""Likelihood-ratio policy-gradient estimators with their baselines (the lecture's "Policy Gradients").

All estimate ``grad J`` for ``J = E[sum_t gamma^t r_t]`` from ``E`` episodes, given the per-sample scores
``s_t = grad log pi(a_t | s_t)`` (:func:`per_sample_scores`):

* REINFORCE (Williams 1992): ``g = 1/E sum_e psi_e (R_e - b)``, ``psi_e = sum_t s_t``, ``R_e = sum_t gamma^t r_t``;
  baselines ``b``: none, the average return, the per-parameter optimal (minimum-variance) baseline
  ``b_h = sum_e psi_eh^2 R_e / sum_e psi_eh^2`` (Peters & Schaal 2008, eq. 9), or one value per episode (the
  critic's ``V(s_0)``);
* GPOMDP (Baxter & Bartlett 2001): ``g = 1/E sum_e sum_t (sum_{j <= t} s_j) (gamma^t r_t - b_t)``, the reward at
  ``t`` weighted by the scores before it only, with the time-dependent optimal baseline
  ``b_th = sum_e c_eth^2 gamma^t r_et / sum_e c_eth^2``, ``c_et = sum_{j <= t} s_ej`` (Peters & Schaal 2008, eq.
  12). Episodes of a batch may end at different times (a fall, a goal): the sums over ``t`` then run to the
  batch's longest episode, an ended episode sitting in its absorbing state with ``r_t = 0`` and its score frozen at
  ``c_e,T_e-1`` (no actions after the end). Summing over the episodes still alive at ``t`` only would make the
  baseline term ``b_t sum_e 1[T_e > t] c_et`` correlate with survival, which depends on the actions: biased, and on
  a task that pays 1 per step alive it cancels the whole gradient (``b_t = gamma^t`` exactly).

Each episode's baseline is estimated from the *other* episodes of the batch (leave-one-out), which keeps the
estimators unbiased: a baseline fitted on the episode it is subtracted from correlates with its score (measured on
the linear-quadratic test: the in-batch optimal baselines biased the log-std gradient by 4-6 standard errors at 10
episodes per batch). The policy-gradient theorem's form ``sum_t s_t gamma^t (G_t - V(s_t))`` with a critic is
computed by the algorithms through a surrogate loss, without per-sample scores.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.preprocessing import preprocess_obs
from torch.func import functional_call, grad, vmap
from torch.utils._pytree import tree_map

__all__ = ["gpomdp_gradient", "per_sample_scores", "reinforce_gradient", "segment_sums"]


class _LogProb(th.nn.Module):
    """``(obs, actions) -> log pi(a | s)`` of a policy, for ``functional_call``."""

    def __init__(self, policy: ActorCriticPolicy, discrete: bool):
        super().__init__()
        self.policy, self.discrete = policy, discrete

    def forward(self, obs: Any, actions: th.Tensor) -> th.Tensor:
        # SB3's distributions take Box actions flattened, (n, prod(shape)), as its rollout buffer stores them
        acts = actions.long().flatten() if self.discrete else actions.reshape(actions.shape[0], -1)
        return self.policy.get_distribution(obs).log_prob(acts)


def _has_categorical_part(space: spaces.Space) -> bool:
    """Whether SB3 one-hot encodes (part of) observations of ``space`` (``F.one_hot`` reads the values: it cannot
    run under ``vmap``)."""
    if isinstance(space, spaces.Dict):
        return any(_has_categorical_part(s) for s in space.spaces.values())
    return isinstance(space, spaces.Discrete | spaces.MultiDiscrete)


def _space_of(preprocessed: Any) -> spaces.Space:
    """A float ``Box`` (``Dict`` of them) shaped like SB3-preprocessed observations, whose own preprocessing is the
    identity (``.float()`` of float32 values)."""
    if isinstance(preprocessed, dict):
        return spaces.Dict({k: _space_of(v) for k, v in preprocessed.items()})
    return spaces.Box(-np.inf, np.inf, tuple(preprocessed.shape[1:]), np.float32)


@contextlib.contextmanager
def _observation_space(policy: ActorCriticPolicy, space: spaces.Space) -> Iterator[None]:
    """Swap the space that drives the policy's observation preprocessing (restored on exit)."""
    original = policy.observation_space
    policy.observation_space = space
    try:
        yield
    finally:
        policy.observation_space = original


def per_sample_scores(
    policy: ActorCriticPolicy,
    params: Sequence[th.nn.Parameter],
    obs: Any,
    actions: th.Tensor,
    discrete: bool = False,
    chunk_size: int | None = 256,
) -> th.Tensor:
    """The score ``grad_theta log pi(a_i | s_i)`` of every sample, one row each: per-sample gradients by
    ``torch.func.vmap(grad(...))`` (linear in ``n``; a Jacobian of the batched log-probabilities would cost one
    backward pass over the whole batch per sample). Memory is ``n x P`` floats.

    Observations with a Discrete or MultiDiscrete part (also inside a Dict) are preprocessed by SB3's
    ``preprocess_obs`` (one-hot encoding, image scaling) on the whole batch first, outside ``vmap``, and the policy
    reads them through a float space for the vmapped pass (its preprocessing is then the identity): the same
    values, the same scores. Other observations take the vmapped path as they are.

    :param policy: the policy.
    :param params: the parameters ``theta`` (e.g. the actor's), a subset of the policy's.
    :param obs: observations ``(n, ...)`` (or a dict of them).
    :param actions: actions ``(n, ...)``; Box actions of any shape (flattened per sample, as SB3 does).
    :param discrete: the actions are indices (Discrete action space).
    :param chunk_size: samples vectorised at once (memory vs speed; None: all).
    :return: ``(n, P)`` scores, columns in the order of ``params``.
    """
    names = {id(p): name for name, p in policy.named_parameters()}
    missing = [p for p in params if id(p) not in names]
    if missing:
        raise ValueError("params must be parameters of the policy")
    keys = ["policy." + names[id(p)] for p in params]
    module = _LogProb(policy, discrete)

    def log_prob(values: dict[str, th.Tensor], one_obs: Any, one_action: th.Tensor) -> th.Tensor:
        batched = tree_map(lambda x: x.unsqueeze(0), one_obs)
        # tie_weights=False: SB3 shares one features-extractor module under three names; with weight tying
        # functional_call put new Parameter objects into the policy on restoring them (measured)
        return functional_call(module, values, (batched, one_action.unsqueeze(0)), tie_weights=False)[0]

    values = {k: p.detach() for k, p in zip(keys, params, strict=True)}
    space_swap: contextlib.AbstractContextManager[None] = contextlib.nullcontext()
    if _has_categorical_part(policy.observation_space):
        obs = preprocess_obs(obs, policy.observation_space, normalize_images=policy.normalize_images)
        space_swap = _observation_space(policy, _space_of(obs))
    validate = th.distributions.Distribution._validate_args
    th.distributions.Distribution.set_default_validate_args(False)  # value checks are control flow under vmap
    try:
        with space_swap:
            grads = vmap(grad(log_prob), in_dims=(None, 0, 0), chunk_size=chunk_size)(values, obs, actions)
    finally:
        th.distributions.Distribution.set_default_validate_args(validate)
    n = actions.shape[0]
    return th.cat([grads[k].reshape(n, -1) for k in keys], dim=1).detach()


def _safe_ratio(num: th.Tensor, den: th.Tensor, full_den: th.Tensor) -> th.Tensor:
    """``num / den`` for a leave-one-out baseline, 0 where ``den`` is negligible against the full sum (the others
    carry no information there, and a difference of two nearly equal sums is rounding noise).

    :param num: leave-one-out numerators.
    :param den: leave-one-out denominators.
    :param full_den: the denominators over all samples (broadcastable).
    :return: the baselines.
    """
    reliable = den > 1e-8 * full_den
    return th.where(reliable, num / th.where(reliable, den, th.ones_like(den)), th.zeros_like(num))


def segment_sums(values: th.Tensor, segment: th.Tensor, n_segments: int) -> th.Tensor:
    """Sum rows per segment.

    :param values: ``(n, ...)``.
    :param segment: ``(n,)`` segment index of each row.
    :param n_segments: number of segments.
    :return: ``(n_segments, ...)``.
    """
    out = th.zeros((n_segments, *values.shape[1:]), dtype=values.dtype, device=values.device)
    return out.index_add_(0, segment, values)


def reinforce_gradient(
    scores: th.Tensor,
    segment: th.Tensor,
    segment_returns: th.Tensor,
    baseline: str | th.Tensor = "optimal",
) -> th.Tensor:
    """REINFORCE's estimate of ``grad J`` (module docstring).

    :param scores: per-sample scores ``(n, P)``.
    :param segment: episode index of each sample ``(n,)``.
    :param segment_returns: discounted return of each episode ``(E,)``.
    :param baseline: ``"none"``, ``"mean"``, ``"optimal"`` (per parameter; both leave-one-out), or a tensor
        ``(E,)`` of one baseline per episode (e.g. the critic's ``V(s_0)``).
    :return: ``(P,)`` gradient estimate.
    """
    n_episodes = int(segment_returns.shape[0])
    psi = segment_sums(scores, segment, n_episodes)  # (E, P)
    returns = segment_returns[:, None]
    if isinstance(baseline, th.Tensor):
        b: th.Tensor = baseline.reshape(-1, 1)
    elif baseline == "none":
        b = th.zeros(1, 1, dtype=scores.dtype, device=scores.device)
    elif baseline == "mean":
        b = (returns.sum() - returns) / max(n_episodes - 1, 1)  # leave-one-out
    elif baseline == "optimal":
        psi2 = psi**2
        others = 1.0 - th.eye(n_episodes, dtype=psi.dtype, device=psi.device)  # sums over the other episodes
        # leave-one-out sums formed directly (no cancellation), (E, P); 0 where the others' scores all vanish
        b = _safe_ratio(others @ (psi2 * returns), others @ psi2, th.zeros_like(psi2))
    else:
        raise ValueError(f"unknown baseline {baseline!r}: use 'none', 'mean', 'optimal' or a tensor of values")
    return (psi * (returns - b)).mean(0)


def gpomdp_gradient(
    scores: th.Tensor,
    segment: th.Tensor,
    timesteps: th.Tensor,
    rewards: th.Tensor,
    discounts: th.Tensor,
    n_episodes: int,
    baseline: str = "optimal",
) -> th.Tensor:
    """GPOMDP's estimate of ``grad J`` with no or the time-dependent optimal baseline (module docstring): ``g = 1/E
    sum_e sum_{t < T} c_et (gamma^t r_et - b_t^(-e))`` with ``T`` the batch's longest episode and, for ``t >= T_e``
    (episode ``e`` ended), ``r_et = 0`` and ``c_et = c_e,T_e-1``. Each ended episode costs one ``(T - T_e, P)``
    pass over its absorbing steps: up to ``E`` times the cost of the samples themselves when one episode is long and
    the others short (measured in review, 40 episodes, one of 1000 steps, ``P = 4546``: 8.8 s, where the alive-only
    sums took 0.8 s).

    :param scores: per-sample scores ``(n, P)``; the samples of an episode contiguous and in time order, from
        ``t = 0`` to its end.
    :param segment: episode index of each sample ``(n,)``, in ``[0, n_episodes)``.
    :param timesteps: time step of each sample ``(n,)``.
    :param rewards: ``r_t`` ``(n,)``.
    :param discounts: ``gamma^t`` ``(n,)``.
    :param n_episodes: ``E``.
    :param baseline: ``"none"`` or ``"optimal"``.
    :return: ``(P,)`` gradient estimate, in float64 (the leave-one-out sums are differences of totals, which float32
        cannot resolve).
    """
    if baseline not in ("none", "optimal"):
        raise ValueError(f"unknown baseline {baseline!r} for GPOMDP's estimator: use 'none' or 'optimal'")
    scores, rewards, discounts = scores.double(), rewards.double(), discounts.double()
    cumulative = th.cumsum(scores, dim=0)
    first = th.ones_like(segment, dtype=th.bool)
    first[1:] = segment[1:] != segment[:-1]
    starts = th.nonzero(first).flatten()
    before_episode = (cumulative - scores)[starts][th.cumsum(first.long(), 0) - 1]
    c = cumulative - before_episode  # c_t = sum_{j <= t} s_j within the episode
    term = (discounts * rewards)[:, None]
    if baseline == "none":  # an ended episode adds c_e,T_e-1 * (0 - 0)
        return (c * term).sum(0) / n_episodes
    last = th.ones_like(first)
    last[:-1] = first[1:]
    final_c = c[last]  # c_e,T_e-1 of each episode (in sample order)
    ends = timesteps[last] + 1  # T_e
    n_times = int(timesteps.max()) + 1  # T
    c2, final_c2 = c**2, final_c**2
    num = segment_sums(c2 * term, timesteps, n_times)  # per time step; ended episodes add r = 0
    # an episode that ended at T_e adds its final c^2 to the denominators of T_e, ..., T - 1
    den = segment_sums(c2, timesteps, n_times) + th.cumsum(segment_sums(final_c2, ends, n_times + 1), 0)[:n_times]
    # leave-one-out; where the sample dominates its time step the difference is unreliable and b falls to 0
    b = _safe_ratio(num[timesteps] - c2 * term, den[timesteps] - c2, den[timesteps])
    g = (c * (term - b)).sum(0)
    for e in th.nonzero(ends < n_times).flatten().tolist():  # ended episodes: absorbing steps T_e, ..., T - 1
        t0 = int(ends[e])
        b_absorbed = _safe_ratio(num[t0:], den[t0:] - final_c2[e], den[t0:])
        g -= final_c[e] * b_absorbed.sum(0)
    return g / n_episodes
