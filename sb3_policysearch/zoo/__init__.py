"""rl_zoo3 integration: every registered algorithm of the package as an RL Zoo algorithm.

:func:`register_with_zoo` adds each algorithm of :data:`sb3_policysearch.registry.ALGORITHMS` to rl_zoo3's
``ALGOS`` under its zoo key (the class name lowercased; ours take precedence, so ``trpo`` is this package's
TRPO), with an optuna sampler (:mod:`sb3_policysearch.zoo.samplers`). :func:`config_path` is the packaged
``zoo_configs/<algo>.yml``, used when no ``-conf`` is given. ``python -m sb3_policysearch.train`` /
``enjoy`` / ``record_video`` / ``push_to_hub`` / ``load_from_hub`` are rl_zoo3's command lines on top of it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import pathlib
import sys
import textwrap
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_policysearch.registry import ALGORITHMS

__all__ = [
    "TRUST_FLAG",
    "config_path",
    "enjoy_main",
    "import_rl_zoo3",
    "record_video_main",
    "register_env_of",
    "register_with_zoo",
    "train_main",
    "with_default_config",
    "zoo_algorithm",
]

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


def register_with_zoo() -> None:
    """Add every algorithm of the registry to rl_zoo3's ``ALGOS``, samplers and trial converters."""
    import_rl_zoo3()
    from rl_zoo3 import hyperparams_opt, utils

    from sb3_policysearch.zoo.samplers import convert, sampler_for

    samplers: dict[str, Any] = hyperparams_opt.HYPERPARAMS_SAMPLER
    converters: dict[str, Any] = hyperparams_opt.HYPERPARAMS_CONVERTER
    for name, cls in ALGORITHMS.items():
        utils.ALGOS[name] = cls
        samplers[name] = sampler_for(name, cls)
        converters[name] = convert


def zoo_algorithm(name: str) -> type[BaseAlgorithm]:
    """The class of an RL Zoo algorithm key: this package's (``cem``, ``trpo``, ...) or rl_zoo3's (``ppo``, ``sac``,
    ``tqc``, ...).

    :param name: zoo key.
    :return: the class.
    :raises ValueError: for a key neither knows.
    """
    register_with_zoo()
    from rl_zoo3.utils import ALGOS

    if name not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}: one of {', '.join(sorted(ALGOS))}")
    return ALGOS[name]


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


# ------------------------------------------------------------------------------------------------ command lines
#: the flag that lets a command line unpickle or evaluate what a file holds
TRUST_FLAG = "--trust-remote-code"
TRUST_HELP = (
    "allow what runs code from the files: a checkpoint without pickle-free state (SB3's load), vecnormalize.pkl, "
    "replay_buffer.pkl, rl_zoo3's unsafe YAML loader and its evaluated 'normalize' strings, and any wrapper a "
    "config names. Only for files from a source you trust"
)
#: the pickle-free normalisation statistics of a run, beside rl-zoo's ``vecnormalize.pkl``
RUN_VEC_NORMALIZE_JSON = "vec_normalize.json"
RUN_VEC_NORMALIZE_PICKLE = "vecnormalize.pkl"
RUN_REPLAY_BUFFER_PICKLE = "replay_buffer.pkl"


def _wants_help(argv: list[str]) -> bool:
    return any(a in ("-h", "--help") for a in argv)


def _refuse_pickle(path: pathlib.Path, what: str, instead: str) -> Any:
    from sb3_policysearch.hub import UnsafeCheckpointError

    return UnsafeCheckpointError(
        f"{path} holds {what} only as a pickle, and unpickling it runs code from the file. {instead} Pass "
        f"{TRUST_FLAG} only if you trust its source (a run you made yourself)."
    )


def _load_checkpoint(path: Any, trust_remote_code: bool, **kwargs: Any) -> BaseAlgorithm:
    """:func:`sb3_policysearch.hub.load_checkpoint`, its refusal naming the command-line flag."""
    from sb3_policysearch import hub

    try:
        return hub.load_checkpoint(path, trust_remote_code=trust_remote_code, **kwargs)
    except hub.UnsafeCheckpointError as exc:
        raise hub.UnsafeCheckpointError(f"{exc} (on the command line: {TRUST_FLAG})") from exc


def _report_training(manager: Any, model: BaseAlgorithm) -> None:
    """What a training run ends with: the model file, the last evaluation, and how to play it."""
    import numpy as np
    from stable_baselines3.common.callbacks import EvalCallback

    save_path = pathlib.Path(manager.save_path)
    print(f"Saved the model to {save_path / manager.env_name}.zip")
    if model.get_vec_normalize_env() is not None:
        print(f"Saved the normalisation statistics to {pathlib.Path(manager.params_path) / RUN_VEC_NORMALIZE_JSON}")
    evaluations = [c for c in manager.callbacks if isinstance(c, EvalCallback) and c.evaluations_results]
    if evaluations:
        last = evaluations[0]
        returns = np.asarray(last.evaluations_results[-1], dtype=float)
        best = pathlib.Path(last.best_model_save_path or save_path) / "best_model.zip"
        print(
            f"Last evaluation at {last.evaluations_timesteps[-1]} steps: mean return {returns.mean():.2f} +/- "
            f"{returns.std():.2f} over {returns.size} episodes; best {last.best_mean_reward:.2f} ({best})"
        )
    else:
        print(f"No evaluation ran during training (--eval-freq N evaluates every N steps; {save_path} has the model)")
    exp_id = save_path.name.removeprefix(f"{manager.env_name}_")
    select = f" --exp-id {exp_id}" if exp_id.isdigit() else ""
    print(
        f"Play it: python -m sb3_policysearch.enjoy --algo {manager.algo} --env {manager.env_name.gym_id} "
        f"-f {save_path.parent.parent}{select}"
    )


def _experiment_manager(trust_remote_code: bool, population_evaluator: str | None = None) -> type:
    """rl_zoo3's ``ExperimentManager`` with the loads of ``-i`` (continue training) made pickle-free.

    - the model is loaded with :func:`sb3_policysearch.hub.load_checkpoint` (never SB3's ``load`` unless trusted);
    - its normalisation statistics come from the run's ``vec_normalize.json``; ``vecnormalize.pkl`` and
      ``replay_buffer.pkl`` are read only when trusted, else refused;
    - a fresh run never reads a ``vecnormalize.pkl`` (rl_zoo3 looks for one in the working directory);
    - the final save also writes ``vec_normalize.json``, and the run ends with the model file, the last
      evaluation and the enjoy command; ``-f logs/`` gives ``logs/<algo>/...`` paths (no ``//``);
    - an episodic algorithm's ``population_evaluator`` (the YAML key, or ``--population-evaluator`` on the command
      line, which wins) becomes the evaluator object (:mod:`sb3_policysearch.zoo.distributed`); ``config.yml``
      keeps the plain value.
    """
    from rl_zoo3.exp_manager import ExperimentManager
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize

    from sb3_policysearch import hub

    class CheckedExperimentManager(ExperimentManager):
        def __init__(self, args: Any, algo: str, env_id: str, log_folder: str, *rest: Any, **kwargs: Any) -> None:
            super().__init__(args, algo, env_id, os.path.normpath(log_folder), *rest, **kwargs)

        def _preprocess_hyperparams(self, hyperparams: dict[str, Any]) -> Any:
            spec = hyperparams.pop("population_evaluator", None)
            if population_evaluator is not None:
                spec = population_evaluator
            processed = super()._preprocess_hyperparams(hyperparams)
            if spec is not None and spec != "local":
                from sb3_policysearch.episodic.base import EpisodicAlgorithm
                from sb3_policysearch.zoo.distributed import build_population_evaluator

                if not issubclass(zoo_algorithm(self.algo), EpisodicAlgorithm):
                    raise ValueError(
                        f"population_evaluator is for the episodic algorithms (cem, cmaes, more, ...), not {self.algo}"
                    )
                processed[0]["population_evaluator"] = build_population_evaluator(
                    spec, self.env_name.gym_id, self.env_kwargs, processed[1]
                )
            return processed

        def _saved_statistics(self) -> tuple[pathlib.Path, pathlib.Path]:
            folder = pathlib.Path(self.trained_agent).parent / self.env_name
            return folder / RUN_VEC_NORMALIZE_JSON, folder / RUN_VEC_NORMALIZE_PICKLE

        def _maybe_normalize(self, env: VecEnv, eval_env: bool) -> VecEnv:
            if self.continue_training:
                stats, pickled = self._saved_statistics()
                if stats.is_file():
                    print(f"Loading saved VecNormalize stats from {stats}")
                    return hub.load_vec_normalize(stats, env, training=not eval_env)
                if pickled.is_file():
                    if not trust_remote_code:
                        raise _refuse_pickle(pickled, "the normalisation statistics", f"Write {stats} instead.")
                    return super()._maybe_normalize(env, eval_env)
            if not self.normalize:
                return env
            kwargs = dict(self.normalize_kwargs)
            if eval_env:
                kwargs.update(norm_reward=False, training=False)
            return VecNormalize(env, **kwargs)

        def _load_pretrained_agent(self, hyperparams: dict[str, Any], env: VecEnv) -> BaseAlgorithm:
            print(f"Loading pretrained agent {self.trained_agent}")
            settings = {k: v for k, v in hyperparams.items() if k not in ("policy", "policy_kwargs")}
            model = _load_checkpoint(
                self.trained_agent,
                algo=zoo_algorithm(self.algo),
                env=env,
                device=str(self.device),
                trust_remote_code=trust_remote_code,
                seed=self.seed,
                tensorboard_log=self.tensorboard_log,
                verbose=self.verbose,
                **settings,
            )
            buffer = pathlib.Path(self.trained_agent).parent / RUN_REPLAY_BUFFER_PICKLE
            if buffer.is_file():
                if not trust_remote_code:
                    raise _refuse_pickle(buffer, "a replay buffer", "Move it away to continue with an empty buffer.")
                print("Loading replay buffer")
                model.load_replay_buffer(str(buffer), truncate_last_traj=self.truncate_last_trajectory)  # type: ignore[attr-defined]
            return model

        def save_trained_model(self, model: BaseAlgorithm) -> None:
            super().save_trained_model(model)
            normalize = model.get_vec_normalize_env()
            if normalize is not None:
                hub.save_vec_normalize(normalize, pathlib.Path(self.params_path) / RUN_VEC_NORMALIZE_JSON)
            _report_training(self, model)

    return CheckedExperimentManager


def _help_with_trust_flag(main: Any, argv: list[str]) -> None:
    """Print rl_zoo3's help of a command with the package's flag added."""
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer), contextlib.suppress(SystemExit):
        run_zoo_command(main, argv)
    print(buffer.getvalue().rstrip())
    from sb3_policysearch.zoo.distributed import EVALUATOR_FLAG, EVALUATOR_HELP

    print(f"\nsb3_policysearch options:\n  {TRUST_FLAG}\n{textwrap.indent(textwrap.fill(TRUST_HELP, 96), ' ' * 22)}")
    print(f"  {EVALUATOR_FLAG} {{local,ray,ray:N}}\n{textwrap.indent(textwrap.fill(EVALUATOR_HELP, 96), ' ' * 22)}")


def train_main(argv: list[str]) -> None:
    """``python -m sb3_policysearch.train``: rl_zoo3's training command line with the package's algorithms, the
    shipped configs, and pickle-free loading for ``-i`` (see :func:`_experiment_manager`).

    :param argv: command-line arguments (``--trust-remote-code`` among them or not).
    """
    from sb3_policysearch.zoo.distributed import pop_evaluator_flag

    args, trust = pop_flag(list(argv), TRUST_FLAG)
    args, evaluator = pop_evaluator_flag(args)
    register_with_zoo()
    import rl_zoo3.train as zoo_train

    if _wants_help(args):
        _help_with_trust_flag(zoo_train.train, args)
        return
    args = with_default_config(args)
    register_env_of(args)
    original = zoo_train.ExperimentManager
    manager = _experiment_manager(trust, evaluator)
    setattr(zoo_train, "ExperimentManager", manager)  # noqa: B010  (what rl_zoo3's train builds)
    try:
        run_zoo_command(zoo_train.train, args)
    finally:
        setattr(zoo_train, "ExperimentManager", original)  # noqa: B010


def _play_parser(video: bool) -> argparse.ArgumentParser:
    """The flags of rl_zoo3's enjoy (or record_video) command line, plus ``--trust-remote-code``."""
    from huggingface_sb3 import EnvironmentName
    from rl_zoo3.utils import ALGOS, StoreDict

    module = "record_video" if video else "enjoy"
    parser = argparse.ArgumentParser(
        prog=f"python -m sb3_policysearch.{module}",
        description=(
            ("Record a video of" if video else "Run")
            + " a trained agent of an RL Zoo log folder. The model is loaded pickle-free, config.yml and args.yml "
            "are read as plain, checked YAML, and the normalisation statistics come from vec_normalize.json: "
            f"nothing from the files runs unless {TRUST_FLAG} is given."
        ),
    )
    parser.add_argument("--env", type=EnvironmentName, default="CartPole-v1", help="environment ID")
    parser.add_argument("-f", "--folder", default="rl-trained-agents", help="log folder")
    parser.add_argument("--algo", default="ppo", choices=sorted(ALGOS), help="RL algorithm (zoo key)")
    parser.add_argument(
        "-n", "--n-timesteps", type=int, default=1000, help="video length" if video else "number of timesteps"
    )
    parser.add_argument("--n-envs", type=int, default=1, help="number of environments")
    parser.add_argument("--exp-id", type=int, default=0, help="experiment ID (0: the latest, -1: no run folder)")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--device", default="auto", help="PyTorch device (cpu, cuda, ...)")
    parser.add_argument("--deterministic", action="store_true", help="deterministic actions")
    parser.add_argument("--stochastic", action="store_true", help="stochastic actions")
    parser.add_argument("--no-render", action="store_true", help="do not render the environment")
    parser.add_argument("--load-best", action="store_true", help="load best_model.zip instead of the final model")
    parser.add_argument("--load-checkpoint", type=int, help="load the checkpoint saved at this number of timesteps")
    parser.add_argument("--load-last-checkpoint", action="store_true", help="load the last checkpoint")
    parser.add_argument(
        "--env-kwargs", type=str, nargs="+", action=StoreDict, help="keyword arguments of the env (key:value)"
    )
    parser.add_argument("--custom-objects", action="store_true", help="accepted for rl_zoo3 compatibility")
    parser.add_argument(TRUST_FLAG, action="store_true", help=TRUST_HELP)
    if video:
        parser.add_argument("-o", "--output-folder", help="video folder (default: <run>/videos)")
    else:
        parser.add_argument("--num-threads", type=int, default=-1, help="PyTorch threads (-1: the default)")
        parser.add_argument("--verbose", type=int, default=1, help="0: no output, 1: episode returns")
        parser.add_argument("--norm-reward", action="store_true", help="accepted for rl_zoo3 compatibility")
        parser.add_argument("--reward-log", default="", help="folder of a Monitor file of the episodes")
        parser.add_argument("--gym-packages", nargs="+", default=[], help="modules to import (they register envs)")
        parser.add_argument("-P", "--progress", action="store_true", help="show a progress bar")
    return parser


def _saved_settings(params: pathlib.Path, trust: bool) -> tuple[dict[str, Any], dict[str, Any], str | None]:
    """The hyperparameters, env keyword arguments and statistics folder of a run's ``<env>/`` folder."""
    config_file, args_file = params / "config.yml", params / "args.yml"
    if trust:  # rl_zoo3's own readers: unsafe YAML, evaluated normalize strings, pickled statistics
        import yaml
        from rl_zoo3.utils import get_saved_hyperparams

        hyperparams, stats_path = get_saved_hyperparams(str(params), test_mode=True)
        saved_args = yaml.load(args_file.read_text(), Loader=yaml.UnsafeLoader) if args_file.is_file() else {}
    else:
        from sb3_policysearch import hub

        hyperparams = (
            hub.sanitize_config(hub.read_plain_yaml(config_file), str(config_file)) if config_file.is_file() else {}
        )
        saved_args = hub.read_plain_yaml(args_file) if args_file.is_file() else {}
        stats_path = str(params) if params.is_dir() else None
    if saved_args is not None and not isinstance(saved_args, dict):
        raise ValueError(f"{args_file} holds a {type(saved_args).__name__}, not a mapping of arguments")
    env_kwargs = hyperparams.pop("env_kwargs", None) or {}
    from_args = (saved_args or {}).get("env_kwargs")
    if from_args is not None:
        env_kwargs = from_args
    if not isinstance(env_kwargs, dict):
        raise ValueError(f"the env_kwargs of {params} are {env_kwargs!r}, not a mapping")
    return hyperparams, dict(env_kwargs), stats_path


def _play_env(
    env_id: str,
    params: pathlib.Path,
    hyperparams: dict[str, Any],
    stats_path: str | None,
    env_kwargs: dict[str, Any],
    args: argparse.Namespace,
    log_dir: str | None,
) -> Any:
    """The env of a run: rl_zoo3's ``create_test_env`` (wrappers checked by :func:`sanitize_config`), then the
    statistics of ``vec_normalize.json`` and the frame stack (rl_zoo3's order)."""
    from rl_zoo3.utils import create_test_env
    from stable_baselines3.common.vec_env import DummyVecEnv, VecFrameStack

    from sb3_policysearch import hub

    trust = args.trust_remote_code
    env = create_test_env(
        env_id,
        n_envs=args.n_envs,
        stats_path=stats_path if trust else None,  # rl_zoo3 unpickles vecnormalize.pkl from there
        seed=args.seed,
        log_dir=log_dir,
        should_render=not args.no_render,
        hyperparams=dict(hyperparams),
        env_kwargs=env_kwargs,
        vec_env_cls=DummyVecEnv,
    )
    if trust or stats_path is None:
        return env
    if hyperparams.get("normalize"):
        stats, pickled = params / RUN_VEC_NORMALIZE_JSON, params / RUN_VEC_NORMALIZE_PICKLE
        if stats.is_file():
            print(f"Loading running average from {stats}")
            env = hub.load_vec_normalize(stats, env)
        elif pickled.is_file():
            raise _refuse_pickle(
                pickled,
                "the normalisation statistics",
                f"Fetch the run with python -m sb3_policysearch.load_from_hub (it writes {stats.name}).",
            )
        else:
            raise FileNotFoundError(f"{params / 'config.yml'} normalises observations, but {stats} is missing")
    n_stack = hyperparams.get("frame_stack") or 0
    if n_stack > 0:
        print(f"Stacking {n_stack} frames")
        env = VecFrameStack(env, n_stack)
    return env


def _space_layout(space: Any) -> Any:
    """What of a space a policy's tensors depend on: its kind, shape, discrete sizes and Dict/Tuple members (not
    the bounds, which wrappers such as ``ClipAction`` change without changing what the policy computes)."""
    from gymnasium import spaces

    if isinstance(space, spaces.Dict):
        return ("Dict", tuple((key, _space_layout(sub)) for key, sub in space.spaces.items()))
    if isinstance(space, spaces.Tuple):
        return ("Tuple", tuple(_space_layout(sub) for sub in space.spaces))
    sizes = getattr(space, "n", None), getattr(space, "nvec", None)
    return (type(space).__name__, tuple(space.shape or ()), str(sizes))


def _check_spaces(model: BaseAlgorithm, env: Any, model_path: str, params: pathlib.Path) -> None:
    """Refuse a model whose observations or actions do not fit the env built for it (a numpy broadcast error at
    the first step otherwise); the env is wrapped as SB3's ``load(env=...)`` would (images transposed).

    :param model: the loaded model.
    :param env: the env built from the run's settings.
    :param model_path: the model file, for the message.
    :param params: the run's settings folder, for the message.
    :raises ValueError: naming the model, the settings folder and the two spaces.
    """
    wrapped = type(model)._wrap_env(env, verbose=0)
    for what, ours, theirs in (
        ("observation", model.observation_space, wrapped.observation_space),
        ("action", model.action_space, wrapped.action_space),
    ):
        if _space_layout(ours) != _space_layout(theirs):
            raise ValueError(
                f"{model_path} does not fit the env built from --env and {params}: the model's {what} space is "
                f"{ours}, the env's is {theirs}; play it on the env it was trained on (--env, --env-kwargs and the "
                "run's config.yml / args.yml)"
            )


def _load_run(args: argparse.Namespace, video: bool) -> tuple[BaseAlgorithm, Any, str, str, bool]:
    """Find, check and load a run of a log folder: (model, env, video name prefix, run folder, deterministic)."""
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import get_model_path
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.utils import set_random_seed

    folder = os.path.normpath(args.folder)
    try:
        prefix, model_path, log_path = get_model_path(
            args.exp_id, folder, args.algo, args.env, args.load_best, args.load_checkpoint, args.load_last_checkpoint
        )
    except (AssertionError, ValueError) as exc:
        raise FileNotFoundError(
            f"{exc}. Train it with python -m sb3_policysearch.train, or fetch it (checked) with python -m "
            f"sb3_policysearch.load_from_hub --algo {args.algo} --env {args.env.gym_id} -orga ORG -f {folder}"
        ) from exc
    print(f"Loading {model_path}")
    set_random_seed(args.seed)
    params = pathlib.Path(log_path) / args.env
    hyperparams, env_kwargs, stats_path = _saved_settings(params, args.trust_remote_code)
    env_kwargs.update(args.env_kwargs or {})
    if video:
        env_kwargs["render_mode"] = "rgb_array"
    log_dir = None if video or not args.reward_log else args.reward_log
    env = _play_env(args.env.gym_id, params, hyperparams, stats_path, env_kwargs, args, log_dir)

    cls = zoo_algorithm(args.algo)
    kwargs: dict[str, Any] = {"seed": args.seed}
    if issubclass(cls, OffPolicyAlgorithm):  # no memory for a replay buffer that playing does not use
        kwargs["buffer_size"] = 1
        if "optimize_memory_usage" in hyperparams:
            kwargs["optimize_memory_usage"] = False
    replay_buffer_class = hyperparams.get("replay_buffer_class", "")
    if video or (isinstance(replay_buffer_class, str) and "HerReplayBuffer" in replay_buffer_class):
        kwargs["env"] = env
    model = _load_checkpoint(
        model_path,
        algo=cls,
        device=args.device,
        trust_remote_code=args.trust_remote_code,
        custom_objects={"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0},
        **kwargs,
    )
    _check_spaces(model, env, model_path, params)
    image_like = ExperimentManager.is_atari(args.env.gym_id) or ExperimentManager.is_minigrid(args.env.gym_id)
    deterministic = not (args.stochastic or (image_like and not args.deterministic))
    return model, env, prefix, log_path, deterministic


def enjoy_main(argv: list[str]) -> None:
    """``python -m sb3_policysearch.enjoy``: play a run of an RL Zoo log folder (rl_zoo3's enjoy flags), with
    nothing unpickled or evaluated unless ``--trust-remote-code``; prints the episodes' returns.

    :param argv: command-line arguments.
    """
    import importlib

    import numpy as np
    import torch as th
    from rl_zoo3.exp_manager import ExperimentManager

    register_with_zoo()
    args = _play_parser(video=False).parse_args(argv)
    for module in args.gym_packages:
        importlib.import_module(module)
    register_env_of(["--env", args.env.gym_id])
    if args.num_threads > 0:
        th.set_num_threads(args.num_threads)
    model, env, _, _, deterministic = _load_run(args, video=False)
    atari = ExperimentManager.is_atari(args.env.gym_id)
    obs = env.reset()
    state, starts = None, np.ones((env.num_envs,), dtype=bool)
    episode_return, length = 0.0, 0
    returns, lengths, successes = [], [], []
    steps: Any = range(args.n_timesteps)
    if args.progress:
        from tqdm.auto import tqdm

        steps = tqdm(steps)
    try:
        for _ in steps:
            action, state = model.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
            obs, reward, done, infos = env.step(action)
            starts = done
            if not args.no_render:
                env.render("human")
            episode_return += float(reward[0])
            length += 1
            if env.num_envs != 1:
                continue
            if atari and args.verbose >= 1 and infos[0].get("episode") is not None:
                print(f"Atari Episode Score: {infos[0]['episode']['r']:.2f}")
                print("Atari Episode Length", infos[0]["episode"]["l"])
            if done[0] and not atari and args.verbose > 0:
                print(f"Episode Reward: {episode_return:.2f}")
                print("Episode Length", length)
                returns.append(episode_return)
                lengths.append(length)
                episode_return, length = 0.0, 0
            if done[0] and infos[0].get("is_success") is not None:
                successes.append(infos[0]["is_success"])
                episode_return, length = 0.0, 0
    except KeyboardInterrupt:
        pass
    if args.verbose > 0 and successes:
        print(f"Success rate: {100 * np.mean(successes):.2f}%")
    if args.verbose > 0 and returns:
        print(f"{len(returns)} Episodes")
        print(f"Mean reward: {np.mean(returns):.2f} +/- {np.std(returns):.2f}")
        print(f"Mean episode length: {np.mean(lengths):.2f} +/- {np.std(lengths):.2f}")
    env.close()


def record_video_main(argv: list[str]) -> pathlib.Path:
    """``python -m sb3_policysearch.record_video``: record a run of an RL Zoo log folder (rl_zoo3's record_video
    flags), loaded as :func:`enjoy_main` loads it.

    :param argv: command-line arguments.
    :return: the video folder.
    """
    import numpy as np
    from stable_baselines3.common.vec_env import VecVideoRecorder

    register_with_zoo()
    args = _play_parser(video=True).parse_args(argv)
    register_env_of(["--env", args.env.gym_id])
    model, env, prefix, log_path, deterministic = _load_run(args, video=True)
    folder = pathlib.Path(args.output_folder or pathlib.Path(log_path) / "videos")
    env = VecVideoRecorder(
        env, str(folder), record_video_trigger=lambda step: step == 0, video_length=args.n_timesteps, name_prefix=prefix
    )
    obs: Any = env.reset()
    state, starts = None, np.ones((env.num_envs,), dtype=bool)
    try:
        for _ in range(args.n_timesteps):
            action, state = model.predict(obs, state=state, episode_start=starts, deterministic=deterministic)
            if not args.no_render:
                env.render()
            obs, _, starts, _ = env.step(action)
    except KeyboardInterrupt:
        pass
    env.close()
    print(f"Saved the video to {folder}")
    return folder
