"""rl_zoo3 integration: every registered algorithm of the package as an RL Zoo algorithm.

:func:`register_with_zoo` adds each algorithm of :data:`sb3_policysearch.registry.ALGORITHMS` to rl_zoo3's
``ALGOS`` under its zoo key (the class name lowercased; ours take precedence, so ``trpo`` is this package's
TRPO), with an optuna sampler (:mod:`sb3_policysearch.zoo.samplers`). :func:`config_path` is the packaged
``zoo_configs/<algo>.yml``, used when no ``-conf`` is given. ``python -m sb3_policysearch.train`` /
``enjoy`` / ``record_video`` / ``push_to_hub`` / ``load_from_hub`` are rl_zoo3's command lines on top of it.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_policysearch.registry import ALGORITHMS

__all__ = ["config_path", "import_rl_zoo3", "register_env_of", "register_with_zoo", "with_default_config"]

_CONFIG_DIRS = (
    pathlib.Path(__file__).resolve().parent.parent / "zoo_configs",  # installed package (a link in the repo)
    pathlib.Path(__file__).resolve().parent.parent.parent / "zoo_configs",  # source checkout
)


def import_rl_zoo3() -> Any:
    """Import rl_zoo3, with an install hint when it is missing.

    :return: the ``rl_zoo3`` module.
    """
    try:
        import rl_zoo3
        import rl_zoo3.hyperparams_opt
        import rl_zoo3.utils
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            f"the RL Zoo command lines need rl_zoo3 ({exc}): pip install 'sb3-policysearch[zoo]'"
        ) from exc
    return rl_zoo3


def config_path(algo: str) -> pathlib.Path:
    """The shipped hyperparameter file of an algorithm.

    :param algo: zoo key.
    :return: path of ``zoo_configs/<algo>.yml``.
    :raises FileNotFoundError: when the package ships none for it.
    """
    for folder in _CONFIG_DIRS:
        path = folder / f"{algo}.yml"
        if path.is_file():
            return path
    raise FileNotFoundError(f"no zoo config for {algo!r} in {[str(d) for d in _CONFIG_DIRS]}: pass -conf FILE")


def _loading_through_checkpoint(cls: type[BaseAlgorithm], trust_remote_code: bool) -> type[BaseAlgorithm]:
    """A subclass of ``cls`` whose ``load`` is :func:`sb3_policysearch.hub.load_checkpoint` (what rl_zoo3's enjoy
    and record_video call); the loaded model is a plain ``cls``."""
    from sb3_policysearch.hub import load_checkpoint

    def load(_klass: type, path: Any, env: Any = None, device: Any = "auto", **kwargs: Any) -> BaseAlgorithm:
        return load_checkpoint(path, algo=cls, env=env, device=device, trust_remote_code=trust_remote_code, **kwargs)

    return type(cls.__name__, (cls,), {"load": classmethod(load), "__module__": cls.__module__})


def register_with_zoo(safe_load: bool = False, trust_remote_code: bool = False) -> None:
    """Add every algorithm of the registry to rl_zoo3's ``ALGOS``, samplers and trial converters.

    :param safe_load: make ``ALGOS[key].load`` go through :func:`sb3_policysearch.hub.load_checkpoint` (for the
        commands that only load models: enjoy, record_video).
    :param trust_remote_code: with ``safe_load``, allow checkpoints that need unpickling.
    """
    import_rl_zoo3()
    from rl_zoo3 import hyperparams_opt, utils

    from sb3_policysearch.zoo.samplers import convert, sampler_for

    samplers: dict[str, Any] = hyperparams_opt.HYPERPARAMS_SAMPLER
    converters: dict[str, Any] = hyperparams_opt.HYPERPARAMS_CONVERTER
    for name, cls in ALGORITHMS.items():
        utils.ALGOS[name] = _loading_through_checkpoint(cls, trust_remote_code) if safe_load else cls
        samplers[name] = sampler_for(name, cls)
        converters[name] = convert


def pop_flag(argv: list[str], flag: str) -> tuple[list[str], bool]:
    """``argv`` without ``flag``, and whether it was there.

    :param argv: arguments.
    :param flag: e.g. ``"--trust-remote-code"``.
    :return: (the rest, present).
    """
    rest = [a for a in argv if a != flag]
    return rest, len(rest) != len(argv)


def _peek(argv: list[str], *names: str) -> str | None:
    """The value of one option in ``argv``, parsed as rl_zoo3's argparse would (abbreviations, ``=`` forms)."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument(*names, dest="value")
    known, _ = parser.parse_known_args(argv)
    return known.value


def with_default_config(argv: list[str]) -> list[str]:
    """``-conf zoo_configs/<algo>.yml`` followed by ``argv`` when the algorithm is ours: a ``-conf`` the user gives
    comes later and wins (argparse keeps the last value).

    :param argv: command-line arguments (without the program name).
    :return: the arguments to hand to rl_zoo3.
    """
    algo = _peek(argv, "--algo")
    if algo is None or algo not in ALGORITHMS:
        return list(argv)
    return ["-conf", str(config_path(algo)), *argv]


def register_env_of(argv: list[str]) -> None:
    """Register the ``--env`` of ``argv`` with Gymnasium when a package provides it (e.g. Gymnasium-Robotics).

    :param argv: command-line arguments.
    """
    from sb3_policysearch.envs import ensure_registered

    env_id = _peek(argv, "--env")
    if env_id is not None:
        ensure_registered(str(env_id))


def run_zoo_command(main: Any, argv: list[str] | None) -> Any:
    """Run an rl_zoo3 command-line function with ``argv`` as its ``sys.argv``.

    :param main: the rl_zoo3 function (parses ``sys.argv``).
    :param argv: arguments (default ``sys.argv[1:]``).
    :return: what it returns.
    """
    saved = sys.argv
    sys.argv = [saved[0], *(sys.argv[1:] if argv is None else argv)]
    try:
        return main()
    finally:
        sys.argv = saved
