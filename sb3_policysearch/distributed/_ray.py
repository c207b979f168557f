"""Importing and starting Ray: the optional ``[ray]`` extra, a clear error without it, and one shared session."""

from __future__ import annotations

import os
import sys
import time
from typing import Any

__all__ = ["free_cpus", "release_session", "require_ray", "use_session"]

_INSTALL = "pip install 'sb3-policysearch[ray]'"
_started_here = 0  # sessions this process opened on a Ray instance it started itself


def require_ray() -> Any:
    """Import Ray.

    :return: the ``ray`` module.
    :raises ImportError: naming the extra to install.
    """
    try:
        import ray
    except ImportError as exc:
        raise ImportError(
            f"sb3_policysearch.distributed needs Ray, which is not installed: {_INSTALL} (Ray >= 2.61)"
        ) from exc
    return ray


def use_session(address: str | None, runtime_env: dict[str, Any] | None, log_to_driver: bool) -> bool:
    """Make sure Ray is initialised: an instance the user started is used as it is (and never shut down here);
    otherwise ``ray.init(address)``, where None is Ray's own choice (``RAY_ADDRESS``, then a cluster started with
    ``ray start`` on this machine, then a new local instance).

    On this machine (no address, no ``RAY_ADDRESS``) the workers get the driver's ``sys.path`` as their
    ``PYTHONPATH``, so that env classes defined in the driver's modules import there; no dashboard starts.

    :param address: the cluster address, or None.
    :param runtime_env: Ray's ``runtime_env`` for the workers (merged with the ``PYTHONPATH`` above).
    :param log_to_driver: print the workers' output here.
    :return: whether this call initialised Ray (the caller then releases it with :func:`release_session`).
    """
    global _started_here
    ray = require_ray()
    if ray.is_initialized():
        if _started_here:
            _started_here += 1
            return True
        return False
    env = dict(runtime_env or {})
    if address in (None, "local") and not os.environ.get("RAY_ADDRESS"):  # workers on this machine
        env_vars = dict(env.get("env_vars") or {})
        paths = [p for p in sys.path if p and os.path.isdir(p)]
        env_vars.setdefault("PYTHONPATH", os.pathsep.join(paths))
        env["env_vars"] = env_vars
    ray.init(address=address, runtime_env=env, include_dashboard=False, log_to_driver=log_to_driver)
    _started_here = 1
    return True


def release_session() -> None:
    """Give back a session opened by :func:`use_session`; the last one shuts down the instance it started."""
    global _started_here
    if _started_here <= 0:
        return
    _started_here -= 1
    if _started_here == 0:
        ray = require_ray()
        if ray.is_initialized():
            ray.shutdown()


def free_cpus(need: float, wait_s: float = 10.0) -> tuple[float, float]:
    """The free and total CPUs of the Ray instance, waiting up to ``wait_s`` for ``need`` of them to be free (actors
    that were just killed give their CPUs back with a delay).

    :param need: CPUs wanted.
    :param wait_s: the most seconds to wait.
    :return: the free CPUs (at least ``need`` unless the wait ran out) and the instance's total.
    """
    ray = require_ray()
    deadline = time.monotonic() + wait_s
    available = float(ray.available_resources().get("CPU", 0.0))
    while available < need and time.monotonic() < deadline:
        time.sleep(0.2)
        available = float(ray.available_resources().get("CPU", 0.0))
    return available, float(ray.cluster_resources().get("CPU", 0.0))
