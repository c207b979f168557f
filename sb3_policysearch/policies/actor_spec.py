"""What a policy tells the episodic engine about its actor: :class:`ActorSpec`.

A policy class opts into episodic search with its own actor by defining ``episodic_actor() -> ActorSpec`` (as
:class:`~sb3_policysearch.policies.goal.GoalErrorPolicy` does); the engine
(:mod:`sb3_policysearch.episodic.actor`) reads it. It lives with the policies so that they need not import the
engine above them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch as th
from torch import nn

__all__ = ["ActorSpec"]


@dataclass
class ActorSpec:
    """Which modules of a policy form its deterministic actor, and how to run it.

    :param modules: the modules whose parameters are searched.
    :param forward: ``forward(policy, obs_tensor) -> outputs`` (Box: the action mean, Discrete: the logits).
    :param extractor: the features extractor in front of ``chain`` (for the numpy fast path).
    :param chain: the layers after the extractor, in order (for the numpy fast path).
    :param numpy_features: a numpy version of a parameter-free feature map in front of ``chain`` (used by the
        fast path instead of ``extractor``).
    :param stateful: a time-indexed policy (:class:`~sb3_policysearch.policies.time_indexed.TimeIndexedPolicy`):
        the batched forward keeps one state row per slot and runs the policy's numpy ``step`` on per-slot
        parameters, instead of ``forward`` or ``chain``.
    """

    modules: list[nn.Module]
    forward: Callable[[Any, Any], th.Tensor]
    extractor: nn.Module | None = None
    chain: list[nn.Module] | None = None
    numpy_features: Callable[[Any], np.ndarray] | None = None
    stateful: Any = None
