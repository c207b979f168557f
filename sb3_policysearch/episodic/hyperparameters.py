"""The search optimizer's hyperparameters of an episodic algorithm: merged, checked and scheduled.

An SB3 class such as :class:`~sb3_policysearch.MORE` names each hyperparameter of its optimizer as a constructor
argument, and also takes ``search_kwargs=`` (what rl-zoo configs and Optuna samplers pass). This module

- merges the two (:func:`merge_search_kwargs`): an entry of ``search_kwargs`` replaces an argument left at its
  default, and a value given both ways, differently, is refused;
- refuses what the optimizer to be built does not take (:func:`optimizer_kwargs`): ``REPS(diagonal=True,
  context=...)`` builds contextual REPS, which has no diagonal form, so it raises instead of silently building a
  full covariance; an argument left at its default is dropped quietly;
- evaluates schedules (:func:`apply_schedules`): a step-size-like hyperparameter may be an SB3 schedule (a function
  of the progress remaining, 1 at the start of ``learn`` and 0 at its end, e.g. ``LinearSchedule(1.0, 0.1, 1.0)``),
  written into the optimizer before each generation, as SB3 does with ``learning_rate``.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterable, Mapping
from typing import Any

__all__ = [
    "ENGINE_SEARCH_PARAMETERS",
    "apply_schedules",
    "check_schedules",
    "merge_search_kwargs",
    "optimizer_kwargs",
    "optimizer_parameters",
]

#: constructor parameters of a search optimizer that the engine sets itself (``sigma`` and ``population_size``
#: are arguments of every episodic algorithm; ``generation_offsets`` follows ``common_random_numbers``;
#: ``context_dim`` and ``features`` follow ``context`` and ``context_features``)
ENGINE_SEARCH_PARAMETERS = frozenset(
    {"self", "dim", "mean", "sigma", "seed", "population_size", "context_dim", "features", "generation_offsets"}
)


def optimizer_parameters(optimizer_class: type) -> dict[str, inspect.Parameter]:
    """The hyperparameters of a search optimizer class: its constructor's parameters less those the engine sets.

    :param optimizer_class: a search optimizer class.
    :return: name -> parameter.
    """
    parameters = inspect.signature(optimizer_class).parameters
    return {k: p for k, p in parameters.items() if k not in ENGINE_SEARCH_PARAMETERS}


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a is b or a == b)
    except (TypeError, ValueError):  # e.g. arrays
        return False


def merge_search_kwargs(
    algorithm: type, named: Mapping[str, Any], extra: Mapping[str, Any] | None
) -> tuple[dict[str, Any], list[str]]:
    """Merge an algorithm's named hyperparameters with the user's ``search_kwargs``.

    :param algorithm: the SB3 class (its constructor's defaults tell which named values the user set).
    :param named: the named hyperparameters as the constructor received them.
    :param extra: the user's ``search_kwargs`` (None: none).
    :return: the merged hyperparameters, and the sorted names the user set (a named argument that differs from
        its default, or any ``search_kwargs`` entry): only those may be refused by :func:`optimizer_kwargs`.
    :raises ValueError: for a hyperparameter given both ways with different values, or ``search_kwargs`` that is
        not a mapping of names.
    """
    if extra is not None and not (isinstance(extra, Mapping) and all(isinstance(k, str) for k in extra)):
        raise ValueError(f"search_kwargs must be a dict of hyperparameter names to values, got {extra!r}")
    defaults = {k: p.default for k, p in inspect.signature(algorithm).parameters.items()}
    merged = dict(named)
    explicit = {k for k, v in named.items() if k not in defaults or not _same(v, defaults[k])}
    for key, value in (extra or {}).items():
        if key in explicit and not _same(merged[key], value):
            raise ValueError(
                f"{algorithm.__name__}: {key} is given twice, as {key}={merged[key]!r} and in search_kwargs as "
                f"{value!r}: give it once"
            )
        merged[key] = value
        explicit.add(key)
    return merged, sorted(explicit)


def optimizer_kwargs(
    algorithm_name: str, optimizer_class: type, kwargs: Mapping[str, Any], explicit: Iterable[str]
) -> dict[str, Any]:
    """The hyperparameters to build ``optimizer_class`` with: those it takes, schedules at their start value.

    :param algorithm_name: the SB3 class's name (for messages).
    :param optimizer_class: the optimizer to build (the contextual form with ``context=...``).
    :param kwargs: the merged hyperparameters (:func:`merge_search_kwargs`).
    :param explicit: the names the user set; any other that the optimizer does not take is dropped quietly.
    :return: the keyword arguments.
    :raises ValueError: for a hyperparameter the user set that the optimizer does not take.
    """
    accepted = optimizer_parameters(optimizer_class)
    explicit = set(explicit)
    refused = sorted(k for k in kwargs if k not in accepted and k in explicit)
    if refused:
        settable = ", ".join(sorted(accepted)) or "none"
        raise ValueError(
            f"{algorithm_name} builds {optimizer_class.__name__} here, which has no hyperparameter "
            f"{', '.join(refused)}: drop it (its hyperparameters: {settable})"
            + (
                "; it is the contextual form (context=...), and the others apply without a context"
                if "context_dim" in inspect.signature(optimizer_class).parameters
                else ""
            )
        )
    return {k: _start(v) for k, v in kwargs.items() if k in accepted}


def _start(value: Any) -> Any:
    return float(value(1.0)) if callable(value) else value


def check_schedules(algorithm_name: str, schedulable: Iterable[str], kwargs: Mapping[str, Any]) -> None:
    """Refuse a schedule for a hyperparameter that is not a step size.

    :param algorithm_name: the SB3 class's name.
    :param schedulable: the hyperparameters that may follow a schedule.
    :param kwargs: the merged hyperparameters.
    :raises ValueError: naming the hyperparameter and those that may be scheduled.
    """
    allowed = set(schedulable)
    for key, value in kwargs.items():
        if callable(value) and key not in allowed:
            raise ValueError(
                f"{algorithm_name}'s {key} cannot follow a schedule: give a number. Schedules are taken by "
                f"{', '.join(sorted(allowed)) or 'none of its hyperparameters'}"
            )


def apply_schedules(optimizer: Any, kwargs: Mapping[str, Any], progress_remaining: float) -> dict[str, float]:
    """Write each scheduled hyperparameter's value at ``progress_remaining`` into the optimizer.

    :param optimizer: the search optimizer (the hyperparameter is its attribute of the same name).
    :param kwargs: the merged hyperparameters; callables are schedules.
    :param progress_remaining: SB3's progress remaining (1 at the start of ``learn``, 0 at its end).
    :return: name -> value written (to be logged).
    :raises ValueError: when a schedule gives a value that is not a finite number.
    """
    values: dict[str, float] = {}
    for key, schedule in kwargs.items():
        if not callable(schedule):
            continue
        value = float(schedule(progress_remaining))
        if not math.isfinite(value):
            raise ValueError(f"the schedule of {key} gave {value} at progress_remaining={progress_remaining:.4g}")
        if not hasattr(optimizer, key):
            raise TypeError(f"{type(optimizer).__name__} keeps no attribute {key} for its schedule to set")
        setattr(optimizer, key, value)
        values[key] = value
    return values
