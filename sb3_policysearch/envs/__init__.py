"""Environment helpers: make sure that the evaluation tasks are registered with Gymnasium."""

from __future__ import annotations

import importlib

import gymnasium as gym

from sb3_policysearch.envs.linear_quadratic import (
    LinearQuadraticEnv,
    linear_policy_return,
    register_linear_quadratic_env,
    riccati_gains,
)
from sb3_policysearch.envs.robosuite_tasks import (
    ROBOSUITE_ROBOTS,
    ROBOSUITE_TASKS,
    RobosuiteEnv,
    register_robosuite_envs,
    robosuite_env_id,
)
from sb3_policysearch.envs.via_point import (
    ContextualViaPointReachingEnv,
    ViaPointReachingEnv,
    register_via_point_envs,
)

__all__ = [
    "ROBOSUITE_ROBOTS",
    "ROBOSUITE_TASKS",
    "ContextualViaPointReachingEnv",
    "LinearQuadraticEnv",
    "RobosuiteEnv",
    "ViaPointReachingEnv",
    "ensure_registered",
    "linear_policy_return",
    "register_envs",
    "riccati_gains",
    "robosuite_env_id",
]


def register_envs() -> None:
    """Register the package's own env ids with Gymnasium (``import sb3_policysearch`` does it; no simulator is
    imported until an env is made): ``robosuite/<Task>-Panda-v0``, ``ViaPointReaching-v0``,
    ``ContextualViaPointReaching-v0`` and ``LinearQuadratic-v0``."""
    register_robosuite_envs()
    register_via_point_envs()
    register_linear_quadratic_env()


# env id prefixes and the package whose import registers them
_PROVIDERS: dict[str, str] = {
    "Fetch": "gymnasium_robotics",
    "HandManipulate": "gymnasium_robotics",
    "HandReach": "gymnasium_robotics",
    "AntMaze": "gymnasium_robotics",
    "PointMaze": "gymnasium_robotics",
    "Adroit": "gymnasium_robotics",
}


def ensure_registered(env_id: str) -> None:
    """Import the package that registers ``env_id`` when Gymnasium does not know it yet.

    :param env_id: a Gymnasium env id such as ``"FetchReachDense-v4"``.
    :raises ValueError: when the id stays unknown, naming the extra to install.
    """
    if env_id in gym.registry or ":" in env_id:
        return
    if env_id.startswith("robosuite/") or "ViaPointReaching" in env_id or env_id == "LinearQuadratic-v0":
        register_envs()
    for prefix, module in _PROVIDERS.items():
        if env_id.startswith(prefix):
            try:
                gym.register_envs(importlib.import_module(module))
            except ImportError as exc:
                raise ValueError(f"{env_id} needs {module}: pip install 'sb3-policysearch[robotics]'") from exc
            break
    if env_id not in gym.registry:
        raise ValueError(f"unknown env id {env_id!r}: it is not registered with gymnasium")
