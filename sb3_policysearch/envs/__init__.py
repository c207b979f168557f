"""Environment helpers: make sure that the evaluation tasks are registered with Gymnasium."""

from __future__ import annotations

import importlib

import gymnasium as gym

__all__ = ["ensure_registered"]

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
    for prefix, module in _PROVIDERS.items():
        if env_id.startswith(prefix):
            try:
                gym.register_envs(importlib.import_module(module))
            except ImportError as exc:
                raise ValueError(f"{env_id} needs {module}: pip install 'sb3-policysearch[robotics]'") from exc
            break
    if env_id not in gym.registry:
        raise ValueError(f"unknown env id {env_id!r}: it is not registered with gymnasium")
