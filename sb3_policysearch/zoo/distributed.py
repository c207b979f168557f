"""The zoo's population evaluator: ``--population-evaluator local|ray|ray:N`` on the command line, or the YAML key
``population_evaluator: {ray: {num_workers: 8, ...}}`` of an episodic algorithm's entry (the command line wins).
The Ray workers build the run's env as the zoo builds it: ``gym.make(env_id, **env_kwargs)`` under the entry's
``env_wrapper``."""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from sb3_policysearch.envs import ensure_registered

__all__ = ["EVALUATOR_FLAG", "EVALUATOR_HELP", "build_population_evaluator", "make_zoo_env", "pop_evaluator_flag"]

EVALUATOR_FLAG = "--population-evaluator"
EVALUATOR_HELP = (
    "where the episodic algorithms play each generation: 'local' (default, the training env's slots), 'ray' (2 Ray "
    "workers) or 'ray:N' (N workers); joins the cluster of RAY_ADDRESS when set. Overrides the config's "
    "population_evaluator key"
)


def pop_evaluator_flag(argv: list[str]) -> tuple[list[str], str | None]:
    """``argv`` without ``--population-evaluator VALUE`` (or ``=VALUE``), and the value.

    :param argv: arguments.
    :return: (the rest, the value or None).
    :raises ValueError: when the flag has no value.
    """
    rest: list[str] = []
    value: str | None = None
    args = iter(argv)
    for arg in args:
        if arg == EVALUATOR_FLAG:
            value = next(args, None)
            if value is None or value.startswith("-"):
                raise ValueError(f"{EVALUATOR_FLAG} needs a value: local, ray or ray:N")
        elif arg.startswith(EVALUATOR_FLAG + "="):
            value = arg.split("=", 1)[1]
        else:
            rest.append(arg)
    return rest, value


def make_zoo_env(
    env_id: str, env_kwargs: dict[str, Any] | None, wrapper: Callable[[gym.Env], gym.Env] | None
) -> gym.Env:
    """One env as the zoo makes it (SB3's ``Monitor`` is added by ``make_vec_env`` on the worker).

    :param env_id: the registered env id.
    :param env_kwargs: ``gym.make`` keyword arguments.
    :param wrapper: the entry's ``env_wrapper``, or None.
    :return: the env.
    """
    ensure_registered(env_id)
    env = gym.make(env_id, **(env_kwargs or {}))
    return wrapper(env) if wrapper is not None else env


def _ray_arguments() -> list[str]:
    from sb3_policysearch.distributed import RayPopulationEvaluator

    return [p for p in inspect.signature(RayPopulationEvaluator).parameters if p != "env_fn"]


def build_population_evaluator(
    spec: Any, env_id: str, env_kwargs: dict[str, Any] | None, wrapper: Callable[[gym.Env], gym.Env] | None
) -> Any:
    """The evaluator a spec names: ``"local"`` (None: the engine's default), ``"ray"``, ``"ray:N"`` or
    ``{"ray": {argument: value}}``.

    :param spec: the command line's value or the YAML key's.
    :param env_id: the run's env id.
    :param env_kwargs: its ``env_kwargs``.
    :param wrapper: its ``env_wrapper``.
    :return: None or a ``RayPopulationEvaluator``.
    :raises ValueError: for another spec or an unknown argument (naming the allowed ones).
    """
    if spec is None or spec == "local":
        return None
    kwargs: dict[str, Any]
    if isinstance(spec, str) and (spec == "ray" or spec.startswith("ray:")):
        count = spec.partition(":")[2]
        if count and not count.isdigit():
            raise ValueError(f"population_evaluator 'ray:N' needs a number of workers, got {spec!r}")
        kwargs = {"num_workers": int(count)} if count else {}
    elif isinstance(spec, dict) and list(spec) == ["ray"] and isinstance(spec["ray"], dict | None):
        kwargs = dict(spec["ray"] or {})
        unknown = sorted(set(kwargs) - set(_ray_arguments()))
        if unknown:
            raise ValueError(
                f"population_evaluator: unknown RayPopulationEvaluator arguments {unknown}; allowed: "
                f"{', '.join(_ray_arguments())}"
            )
    else:
        raise ValueError(
            f"population_evaluator must be 'local', 'ray', 'ray:N' or {{ray: {{num_workers: N, ...}}}}, got {spec!r}"
        )
    from sb3_policysearch.distributed import RayPopulationEvaluator

    return RayPopulationEvaluator(**kwargs, env_fn=functools.partial(make_zoo_env, env_id, env_kwargs, wrapper))
