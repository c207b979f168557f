"""Checkpoint sharing: a pickle-free loader and Hugging Face Hub packaging in the rl-zoo / huggingface_sb3 layout.

- :func:`load_checkpoint` (from :mod:`sb3_policysearch.common.checkpoint`, also ``sb3_policysearch.load_checkpoint``)
  restores a model from the JSON state and the weights of a zip written by this package's ``save``, and refuses
  to unpickle anything unless the caller opts in (``trust_remote_code=True``).
- :func:`package_to_hub` writes a model repository folder: ``{algo}-{env}.zip``, ``config.yml``, ``args.yml``,
  ``env_kwargs.yml``, ``results.json``, ``train_eval_metrics.zip``, a ``README.md`` model card with model-index
  metadata, ``vec_normalize.json`` (and rl-zoo's ``vec_normalize.pkl``) when the env is normalised, and an
  optional ``replay.mp4``.
- :func:`push_to_hub` uploads such a folder; :func:`load_from_hub` downloads (or reads from the local cache, or a
  local folder) and loads through :func:`load_checkpoint`.

Built on ``huggingface_hub`` directly; ``pyyaml`` and ``huggingface_hub`` (the ``hub`` extra) are imported only by
the functions that need them, so that importing this module, and :func:`load_checkpoint`, work on the core install.
"""

from __future__ import annotations

import datetime
import functools
import json
import math
import pathlib
import shutil
import tempfile
import warnings
import zipfile
import zlib
from typing import Any

import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_policysearch.common.checkpoint import UnsafeCheckpointError, atomic_write, load_checkpoint
from sb3_policysearch.common.safe_state import decode, encode

__all__ = [
    "SAFE_WRAPPERS",
    "WRAPPER_ARGUMENTS",
    "UnsafeCheckpointError",
    "env_name",
    "extract_metrics",
    "fetch_file",
    "load_checkpoint",
    "load_from_hub",
    "load_vec_normalize",
    "model_name",
    "normalize_kwargs",
    "package_to_hub",
    "push_to_hub",
    "read_plain_yaml",
    "sanitize_config",
    "save_vec_normalize",
]


# ---------------------------------------------------------------------------------------------------------- hub
#: files of the repository layout (huggingface_sb3 / rl-zoo)
RESULTS_FILE = "results.json"
CONFIG_FILE = "config.yml"
ARGS_FILE = "args.yml"
ENV_KWARGS_FILE = "env_kwargs.yml"
CARD_FILE = "README.md"
METRICS_FILE = "train_eval_metrics.zip"
VIDEO_FILE = "replay.mp4"
VEC_NORMALIZE_JSON = "vec_normalize.json"
VEC_NORMALIZE_PICKLE = "vec_normalize.pkl"  # rl-zoo's; written for rl_zoo3, never read here


def env_name(env_id: str) -> str:
    """rl-zoo's name of an env in paths (huggingface_sb3's ``EnvironmentName``): slashes become dashes, a
    ``module:`` prefix is dropped.

    :param env_id: Gymnasium id, e.g. ``"ale_py:ALE/Pong-v5"``.
    :return: e.g. ``"ALE-Pong-v5"``.
    """
    return env_id.replace("/", "-").split(":")[-1]


def model_name(algo: str, env_id: str) -> str:
    """The repository's model name, ``{algo}-{env}`` (huggingface_sb3's ``ModelName``).

    :param algo: zoo key.
    :param env_id: Gymnasium id.
    :return: e.g. ``"cem-InvertedPendulum-v5"``.
    """
    return f"{algo}-{env_name(env_id)}"


#: largest YAML file (config.yml, args.yml, env_kwargs.yml) read, in bytes; rl-zoo's are a few KB. Raise it
#: (``sb3_policysearch.hub.YAML_MAX_BYTES = ...``) for a file you trust that is larger
YAML_MAX_BYTES = 1 << 20
#: most nodes a YAML document may hold with every alias expanded where it is used (a "billion laughs" file of a
#: few hundred bytes expands to 10^9 nodes); override as :data:`YAML_MAX_BYTES`
YAML_MAX_NODES = 100_000
#: deepest nesting of a YAML document (rl-zoo's files nest 3 or 4 levels)
YAML_MAX_DEPTH = 64
#: largest ``vec_normalize.json`` read, in bytes
JSON_MAX_BYTES = 64 << 20
#: what ``train_eval_metrics.zip`` may unpack to (the sum of its members' declared sizes, in bytes), and how many
#: members it may have
METRICS_MAX_BYTES = 64 << 20
METRICS_MAX_MEMBERS = 1_000
#: the largest ``epsilon`` a ``vec_normalize.json`` may hold (added to the variance before dividing)
VEC_NORMALIZE_MAX_EPSILON = 1e-2
#: bounds of the integer settings of an rl-zoo config that size what is built (frame stacks, env copies)
CONFIG_INT_RANGES = {"frame_stack": (0, 64), "n_envs": (1, 4096)}
#: the keyword arguments of ``VecNormalize`` that a config's ``normalize`` may set, and their types
NORMALIZE_KWARGS: dict[str, type | tuple[type, ...]] = {
    "norm_obs": bool,
    "norm_reward": bool,
    "clip_obs": (int, float),
    "clip_reward": (int, float),
    "gamma": (int, float),
    "epsilon": (int, float),
    "norm_obs_keys": list,
}


_MAX_STACK = CONFIG_INT_RANGES["frame_stack"][1]
#: the keyword arguments a downloaded config may pass to each of :data:`SAFE_WRAPPERS`, as (kind, low, high):
#: integers that size a buffer (stacks, histories) are capped like ``frame_stack``; others bound time or image size
WRAPPER_ARGUMENTS: dict[str, dict[str, tuple[str, Any, Any]]] = {
    "gymnasium.wrappers.TimeLimit": {"max_episode_steps": ("int", 1, 10**8)},
    "gymnasium.wrappers.ClipAction": {},
    "gymnasium.wrappers.RescaleAction": {"min_action": ("bounds", 0, 4096), "max_action": ("bounds", 0, 4096)},
    "gymnasium.wrappers.FlattenObservation": {},
    "gymnasium.wrappers.FrameStackObservation": {
        "stack_size": ("int", 1, _MAX_STACK),
        "padding_type": ("choice", ("reset", "zero"), None),
    },
    "gymnasium.wrappers.GrayscaleObservation": {"keep_dim": ("bool", None, None)},
    "gymnasium.wrappers.ResizeObservation": {"shape": ("size", 1, 1024)},
    "stable_baselines3.common.atari_wrappers.AtariWrapper": {
        "noop_max": ("int", 0, 10_000),
        "frame_skip": ("int", 1, _MAX_STACK),
        "screen_size": ("int", 1, 1024),
        "terminal_on_life_loss": ("bool", None, None),
        "clip_reward": ("bool", None, None),
        "action_repeat_probability": ("float", 0.0, 1.0),
    },
    "rl_zoo3.wrappers.TimeFeatureWrapper": {"max_steps": ("int", 1, 10**8), "test_mode": ("bool", None, None)},
    "rl_zoo3.wrappers.FrameSkip": {"skip": ("int", 1, _MAX_STACK)},
    "rl_zoo3.wrappers.HistoryWrapper": {"horizon": ("int", 1, _MAX_STACK)},
    "rl_zoo3.wrappers.DelayedRewardWrapper": {"delay": ("int", 1, 10**6)},
    "stable_baselines3.common.vec_env.VecFrameStack": {
        "n_stack": ("int", 1, _MAX_STACK),
        "channels_order": ("choice", ("first", "last"), None),
    },
    "stable_baselines3.common.vec_env.VecTransposeImage": {"skip": ("bool", None, None)},
}

#: wrappers a downloaded config may name (rl_zoo3 imports and instantiates them with the config's arguments): ones
#: that only transform observations, actions or time, and write no files
SAFE_WRAPPERS = frozenset(WRAPPER_ARGUMENTS)
#: keys of a config whose string values rl_zoo3 evaluates as python (``"dict(net_arch=[64])"``): read here as a dict
#: of literals (by the parser of ``normalize`` strings), or refused
LITERAL_DICT_KEYS = ("policy_kwargs", "replay_buffer_kwargs", "monitor_kwargs")


@functools.cache
def _plain_loader() -> type:
    """YAML's safe loader plus the one python tag rl-zoo writes (``OrderedDict`` of its configs), as a dict."""
    import yaml

    class PlainLoader(yaml.SafeLoader):
        depth = 0

        def fetch_flow_collection_start(self, TokenClass: Any) -> None:
            # the scanner's cost grows with the square of the flow nesting: refuse deep files before it is spent
            if self.flow_level >= YAML_MAX_DEPTH:
                raise yaml.YAMLError(f"nested deeper than {YAML_MAX_DEPTH} levels")
            super().fetch_flow_collection_start(TokenClass)

        def compose_node(self, parent: Any, index: Any) -> Any:
            self.depth += 1
            try:
                if self.depth > YAML_MAX_DEPTH:
                    raise yaml.YAMLError(f"nested deeper than {YAML_MAX_DEPTH} levels")
                return super().compose_node(parent, index)
            finally:
                self.depth -= 1

    def ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
        if not isinstance(node, yaml.SequenceNode):
            raise ValueError("an OrderedDict tag without a list of pairs")
        (pairs,) = loader.construct_sequence(node, deep=True)
        return {str(k): v for k, v in pairs}

    PlainLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered_dict)
    return PlainLoader


def _children(node: Any) -> list[Any]:
    import yaml

    if isinstance(node, yaml.MappingNode):
        return [item for pair in node.value for item in pair]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []


def _expanded_size(root: Any, limit: int, where: str) -> int:
    """The number of nodes of a composed YAML document with every alias expanded where it is used, computed on the
    node graph (each node once), refusing recursive aliases and documents above ``limit``."""
    sizes: dict[int, int] = {}
    ancestors: set[int] = set()  # the nodes whose subtree is being counted: a child among them is a cycle
    stack: list[tuple[Any, bool]] = [(root, False)]
    while stack:
        node, counted = stack.pop()
        if counted:
            ancestors.discard(id(node))
            sizes[id(node)] = 1 + sum(sizes[id(child)] for child in _children(node))
            if sizes[id(node)] > limit:
                raise ValueError(
                    f"{where} expands to more than {limit} YAML nodes through its aliases (a 'billion laughs' "
                    "file?); an rl-zoo file has a few dozen (raise sb3_policysearch.hub.YAML_MAX_NODES if you trust it)"
                )
            continue
        if id(node) in sizes:
            continue
        if id(node) in ancestors:
            raise ValueError(f"{where} holds a recursive YAML alias (a structure that contains itself)")
        ancestors.add(id(node))
        stack.append((node, True))
        stack.extend((child, False) for child in _children(node) if id(child) not in sizes)
    return sizes[id(root)]


def _read_capped(path: pathlib.Path, limit: int, what: str, override: str) -> bytes:
    """The bytes of ``path``, refusing a file above ``limit`` before reading it (and one that grows meanwhile)."""
    size = path.stat().st_size
    if size > limit:
        raise ValueError(f"{path} is {size} bytes; {what} is read up to {limit} bytes (raise {override} to trust it)")
    with open(path, "rb") as file:
        raw = file.read(limit + 1)
    if len(raw) > limit:
        raise ValueError(f"{path} is larger than {limit} bytes ({what}; raise {override} if you trust it)")
    return raw


def read_plain_yaml(path: str | pathlib.Path) -> Any:
    """Read an rl-zoo YAML file as plain data (no python objects; rl-zoo's ``OrderedDict`` becomes a dict).

    The file's size is checked before it is read (:data:`YAML_MAX_BYTES`), and the size of the document with its
    aliases expanded before it is built (:data:`YAML_MAX_NODES`).

    :param path: the file.
    :return: the data.
    :raises ValueError: when it holds another python tag (which rl_zoo3's unsafe loader would execute), is too
        large, expands too far through aliases, or is not valid YAML; the message names the file.
    """
    import yaml

    path = pathlib.Path(path)
    raw = _read_capped(path, YAML_MAX_BYTES, "an rl-zoo YAML file", "sb3_policysearch.hub.YAML_MAX_BYTES")
    try:
        loader = _plain_loader()(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path} is not a UTF-8 text file ({exc})") from exc
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _expanded_size(node, YAML_MAX_NODES, str(path))
        return loader.construct_document(node)
    except yaml.constructor.ConstructorError as exc:
        if exc.context is not None:  # a plain value YAML refuses to build, e.g. a base-60 integer of 1000 places
            mark = exc.problem_mark or exc.context_mark
            line = f" at line {mark.line + 1}" if mark is not None else ""
            raise ValueError(f"{path} holds a value that cannot be read{line} ({exc.context}: {exc.problem})") from exc
        raise ValueError(f"{path} holds a python object ({exc.problem}); only plain YAML is read") from exc
    except RecursionError as exc:
        raise ValueError(f"{path} is nested too deeply to be an rl-zoo YAML file") from exc
    except (yaml.YAMLError, AssertionError, TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and str(path) in str(exc):
            raise
        raise ValueError(f"{path} is not a valid rl-zoo YAML file ({exc})") from exc
    finally:
        loader.dispose()


def _literal_dict(text: str, where: str) -> dict[str, Any]:
    """``"dict(a=1, b=True)"`` (or a dict literal) as a dict, accepting literals only (nothing is evaluated)."""
    import ast

    problem = (
        f"{where} {text!r} is not a dict of literals (rl_zoo3 would evaluate it as python code); write plain "
        "values, or pass --trust-remote-code if you trust the run"
    )
    try:
        tree = ast.parse(text, mode="eval").body
        if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict" and not tree.args:
            if any(keyword.arg is None for keyword in tree.keywords):
                raise ValueError(problem)
            return {str(k.arg): ast.literal_eval(k.value) for k in tree.keywords}
        value = ast.literal_eval(tree)
    except (SyntaxError, ValueError, TypeError, MemoryError, RecursionError) as exc:
        raise ValueError(problem) from exc
    if isinstance(value, dict):
        return value
    raise ValueError(problem)


def _check_wrapper_argument(name: str, key: str, value: Any, where: str) -> None:
    """One keyword argument of a wrapper of :data:`SAFE_WRAPPERS`, against its :data:`WRAPPER_ARGUMENTS` entry."""
    kind, low, high = WRAPPER_ARGUMENTS[name][key]
    problem = f"{where}: {name} {key}={value!r}"
    if kind == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{problem} must be true or false")
    elif kind == "int":
        if not (isinstance(value, int) and not isinstance(value, bool) and low <= value <= high):
            raise ValueError(f"{problem} must be an integer in [{low}, {high}]")
    elif kind == "float":
        if not (_number(value) and low <= value <= high):
            raise ValueError(f"{problem} must be a finite number in [{low}, {high}]")
    elif kind == "size":  # an image size: [height, width]
        if not (
            isinstance(value, list)
            and len(value) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and low <= v <= high for v in value)
        ):
            raise ValueError(f"{problem} must be [height, width], integers in [{low}, {high}]")
    elif kind == "bounds":  # a number, or one per action dimension
        items = value if isinstance(value, list) else [value]
        if not (items and len(items) <= high and all(_number(v) for v in items)):
            raise ValueError(f"{problem} must be a finite number or a list of at most {high} of them")
    elif value not in low:  # a choice among the strings of ``low``
        raise ValueError(f"{problem} must be one of {list(low)}")


def _wrapper_entry(item: Any, where: str) -> Any:
    """One wrapper of a config's wrapper list, checked (name, arguments), as rl_zoo3 takes it: a name, or a
    one-key mapping from the name to its keyword arguments (``name: null`` becomes the bare name)."""
    if isinstance(item, dict):
        if len(item) != 1:
            raise ValueError(
                f"{where}: {item!r} must map one wrapper name to its arguments (rl_zoo3 refuses {len(item)}); "
                "list several wrappers as separate items"
            )
        ((name, kwargs),) = item.items()
    elif isinstance(item, list):
        raise ValueError(f"{where} holds a nested list {item!r}; rl_zoo3 takes a wrapper or a flat list of them")
    else:
        name, kwargs = item, None
    if not isinstance(name, str) or name not in SAFE_WRAPPERS:
        raise ValueError(
            f"{where} names {name!r}, which is not one of the wrappers a downloaded config may use "
            f"({', '.join(sorted(SAFE_WRAPPERS))}); pass --trust-remote-code if you trust the run"
        )
    if kwargs is None:
        return name
    if not isinstance(kwargs, dict):
        raise ValueError(f"{where}: the arguments of {name} are {kwargs!r}, not a mapping")
    allowed = WRAPPER_ARGUMENTS[name]
    for key, value in kwargs.items():
        if key not in allowed:
            raise ValueError(
                f"{where}: {name} takes no argument {key!r} from a downloaded config (it takes {sorted(allowed)})"
            )
        _check_wrapper_argument(name, key, value, where)
    return {name: dict(kwargs)}


def _check_wrappers(value: Any, where: str) -> Any:
    """A config's ``env_wrapper`` / ``vec_env_wrapper`` / ``callback``: a wrapper or a flat list of them, each
    checked by :func:`_wrapper_entry`; returned as plain data."""
    if isinstance(value, list):
        return [_wrapper_entry(item, where) for item in value]
    return _wrapper_entry(value, where)


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _check_normalize_value(key: str, item: Any, where: str) -> None:
    """One keyword argument of ``VecNormalize`` from a config: its type and range."""
    expected = NORMALIZE_KWARGS[key]
    if not isinstance(item, expected) or (expected is not bool and isinstance(item, bool)):
        raise ValueError(f"{where}: {key}={item!r} is not of the type VecNormalize takes ({expected})")
    if isinstance(item, list):
        if not all(isinstance(k, str) for k in item):
            raise ValueError(f"{where}: {key}={item!r} must be a list of observation keys")
    elif not isinstance(item, bool):
        number = float(item)  # type: ignore[arg-type]  # an int or a float, checked above
        if not math.isfinite(number):
            raise ValueError(f"{where}: {key}={item!r} must be a finite number")
        if key == "gamma" and not 0 <= number <= 1:
            raise ValueError(f"{where}: gamma={item!r} must be in [0, 1]")
        if key != "gamma" and not number > 0:
            raise ValueError(f"{where}: {key}={item!r} must be > 0")


def normalize_kwargs(value: Any, where: str) -> dict[str, Any] | bool:
    """A config's ``normalize`` as plain data: a bool, or a dict of known ``VecNormalize`` keyword arguments.

    rl-zoo writes it as a bool, a dict, or a string ``"dict(norm_obs=True, norm_reward=False)"`` that rl_zoo3
    evaluates; the string is parsed here for keyword literals only.

    :param value: the config's value.
    :param where: the file and key, for the messages.
    :return: the bool or the dict.
    :raises ValueError: for another type, a string that is not a dict of literals, an unknown key or a bad value.
    """
    if value is None or isinstance(value, bool):
        return bool(value)
    kwargs = _literal_dict(value, where) if isinstance(value, str) else value
    if not isinstance(kwargs, dict):
        raise ValueError(f"{where} is {value!r}: it must be true/false or a dict of VecNormalize arguments")
    for key, item in kwargs.items():
        if key not in NORMALIZE_KWARGS:
            raise ValueError(f"{where} sets {key!r}, which is not one of VecNormalize's {sorted(NORMALIZE_KWARGS)}")
        _check_normalize_value(key, item, where)
    return dict(kwargs)


def sanitize_config(config: Any, where: str = CONFIG_FILE) -> dict[str, Any]:
    """Check an rl-zoo ``config.yml`` (read by :func:`read_plain_yaml`) for what rl_zoo3 would execute or what
    would exhaust memory when the env is built, and return it as plain data.

    - ``normalize``: see :func:`normalize_kwargs` (returned as a bool or a dict);
    - ``env_wrapper``, ``vec_env_wrapper``, ``callback``: names from :data:`SAFE_WRAPPERS` only, each with the
      keyword arguments of :data:`WRAPPER_ARGUMENTS` in their ranges (``name: null`` becomes ``name``);
    - ``policy_kwargs``, ``replay_buffer_kwargs``, ``monitor_kwargs``: a mapping; a string (which rl_zoo3 would
      evaluate) is read as a ``dict(...)`` of literals and returned as a dict, or refused;
    - ``frame_stack``, ``n_envs``: integers in :data:`CONFIG_INT_RANGES`; ``n_timesteps``: a finite number > 0;
      ``policy``: a name; ``env_kwargs``: a mapping;
    - ``population_evaluator``: ``"local"`` only (a Ray evaluator is the user's choice, never a file's).

    :param config: the data.
    :param where: the file, for the messages.
    :return: the config, with ``normalize`` a bool or a dict.
    :raises ValueError: naming the file and the key.
    """
    if config is None:
        return {}
    if not isinstance(config, dict):
        raise ValueError(f"{where} holds a {type(config).__name__}, not a mapping of hyperparameters")
    config = dict(config)
    if "normalize" in config:
        config["normalize"] = normalize_kwargs(config["normalize"], f"{where}: normalize")
    for key in LITERAL_DICT_KEYS:
        value = config.get(key)
        if isinstance(value, str):
            config[key] = _literal_dict(value, f"{where}: {key}")
        elif value is not None and not isinstance(value, dict):
            raise ValueError(f"{where}: {key}={value!r} must be a mapping of keyword arguments")
    for key in ("env_wrapper", "vec_env_wrapper", "callback"):
        if config.get(key) is not None:
            config[key] = _check_wrappers(config[key], f"{where}: {key}")
    for key, (low, high) in CONFIG_INT_RANGES.items():
        value = config.get(key)
        if value is None or value is False:
            continue
        if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
            raise ValueError(f"{where}: {key}={value!r} must be an integer in [{low}, {high}]")
    if "n_timesteps" in config and not (_number(config["n_timesteps"]) and config["n_timesteps"] > 0):
        raise ValueError(f"{where}: n_timesteps={config['n_timesteps']!r} must be a finite number > 0")
    if "policy" in config and not isinstance(config["policy"], str):
        raise ValueError(f"{where}: policy={config['policy']!r} must be the name of a policy")
    if config.get("env_kwargs") is not None and not isinstance(config["env_kwargs"], dict):
        raise ValueError(f"{where}: env_kwargs={config['env_kwargs']!r} must be a mapping")
    if config.get("population_evaluator", "local") != "local":
        raise ValueError(
            f"{where}: population_evaluator={config['population_evaluator']!r} is refused from a downloaded config: it "
            "decides where code runs and whose results are unpickled (a Ray cluster address, a runtime_env that "
            "installs packages). Choose the evaluator yourself: --population-evaluator on the command line"
        )
    return config


def _vec_normalize_state(vec_normalize: VecNormalize) -> dict[str, Any]:
    keys = ("obs_rms", "ret_rms", "clip_obs", "clip_reward", "norm_obs", "norm_reward", "gamma", "epsilon")
    state = {k: getattr(vec_normalize, k) for k in keys}
    state["norm_obs_keys"] = getattr(vec_normalize, "norm_obs_keys", None)
    return {"format": "sb3_policysearch.vec_normalize", "state": encode(state)}


def save_vec_normalize(vec_normalize: VecNormalize, path: str | pathlib.Path) -> pathlib.Path:
    """Write the statistics of a ``VecNormalize`` as a pickle-free ``vec_normalize.json``, atomically: an
    interrupted or failed save leaves the previous file whole.

    :param vec_normalize: the env.
    :param path: the file.
    :return: the path.
    """
    path = pathlib.Path(path)
    text = json.dumps(_vec_normalize_state(vec_normalize), allow_nan=False).encode()
    atomic_write(path, lambda file: file.write(text))
    return path


def load_vec_normalize(path: str | pathlib.Path, venv: VecEnv, training: bool = False) -> VecNormalize:
    """Wrap ``venv`` in a ``VecNormalize`` with the statistics of a ``vec_normalize.json``, checked against
    ``venv``'s observation space.

    :param path: the JSON file written by :func:`save_vec_normalize` (or :func:`package_to_hub`).
    :param venv: the env to wrap.
    :param training: keep updating the statistics and normalise rewards as saved (to continue training); by
        default frozen, returns not normalised: for evaluation.
    :return: the wrapped env.
    :raises ValueError: naming the file and the field, for a file of another format, statistics whose shapes do
        not fit the observation space, a ``clip_obs`` that is not > 0, a non-finite or non-positive variance.
    """
    path = pathlib.Path(path)
    raw = _read_capped(path, JSON_MAX_BYTES, "a vec_normalize.json", "sb3_policysearch.hub.JSON_MAX_BYTES")
    try:
        document = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{path} is not a valid JSON file ({type(exc).__name__}: {exc})") from exc
    return _vec_normalize(document, venv, str(path), training)


def _check_rms(rms: Any, shape: tuple[int, ...], where: str) -> None:
    from stable_baselines3.common.running_mean_std import RunningMeanStd

    if not isinstance(rms, RunningMeanStd):
        raise ValueError(f"{where} is a {type(rms).__name__}, not running statistics (mean, var, count)")
    extra = set(vars(rms)) - {"mean", "var", "count"}
    if extra:
        raise ValueError(f"{where} sets {sorted(extra)}; running statistics hold only mean, var and count")
    for field in ("mean", "var"):
        value = getattr(rms, field, None)
        if not (isinstance(value, (np.ndarray, np.floating)) and np.issubdtype(value.dtype, np.floating)):
            kind = getattr(getattr(value, "dtype", None), "name", type(value).__name__)
            raise ValueError(f"{where}.{field} is not an array of real floats ({kind})")
        setattr(rms, field, np.asarray(value, dtype=np.float64))  # native float64, as RunningMeanStd keeps them
        if value.shape != shape:
            raise ValueError(f"{where}.{field} has shape {value.shape}; the env's observations have shape {shape}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{where}.{field} holds non-finite values")
    if not np.all(rms.var > 0):
        raise ValueError(f"{where}.var holds variances <= 0 (min {float(np.min(rms.var))})")
    if not (_number(rms.count) and rms.count > 0):
        raise ValueError(f"{where}.count={rms.count!r} must be a finite number > 0")


def _check_vec_normalize_state(state: Any, venv: VecEnv, where: str) -> None:
    """The fields of a decoded ``vec_normalize.json`` state: types, ranges, and shapes against ``venv``."""
    from gymnasium import spaces

    if not isinstance(state, dict):
        raise ValueError(f"{where}: state is not a mapping")
    missing = {"obs_rms", "ret_rms", "clip_obs", "clip_reward", "norm_obs", "gamma", "epsilon"} - set(state)
    if missing:
        raise ValueError(f"{where}: state lacks {sorted(missing)}")
    for key in ("norm_obs", "norm_reward"):
        if not isinstance(state.get(key, False), bool):
            raise ValueError(f"{where}: state.{key}={state[key]!r} is not true/false")
    for key in ("clip_obs", "clip_reward", "epsilon"):
        if not (_number(state[key]) and state[key] > 0):
            raise ValueError(f"{where}: state.{key}={state[key]!r} must be a finite number > 0")
    if state["epsilon"] > VEC_NORMALIZE_MAX_EPSILON:
        raise ValueError(
            f"{where}: state.epsilon={state['epsilon']!r} must be in (0, {VEC_NORMALIZE_MAX_EPSILON}] (it is added to "
            "the variance: a large one flattens every observation to 0; VecNormalize's default is 1e-8)"
        )
    if not (_number(state["gamma"]) and 0 <= state["gamma"] <= 1):
        raise ValueError(f"{where}: state.gamma={state['gamma']!r} must be in [0, 1]")
    _check_rms(state["ret_rms"], (), f"{where}: state.ret_rms")
    space = venv.observation_space
    keys = state.get("norm_obs_keys")
    if keys is not None and not (isinstance(keys, list) and all(isinstance(k, str) for k in keys)):
        raise ValueError(f"{where}: state.norm_obs_keys={keys!r} must be null or a list of observation keys")
    if isinstance(space, spaces.Dict):
        if not (isinstance(keys, list) and all(isinstance(k, str) for k in keys)):
            raise ValueError(f"{where}: state.norm_obs_keys={keys!r} must list the keys of the env's Dict observations")
        if not isinstance(state["obs_rms"], dict) or sorted(state["obs_rms"]) != sorted(keys):
            raise ValueError(f"{where}: state.obs_rms must hold statistics for exactly the keys {keys}")
        for key in keys:
            if key not in space.spaces:
                raise ValueError(f"{where}: state.norm_obs_keys names {key!r}; the env has {list(space.spaces)}")
            _check_rms(state["obs_rms"][key], tuple(space.spaces[key].shape or ()), f"{where}: state.obs_rms[{key!r}]")
    else:
        _check_rms(state["obs_rms"], tuple(space.shape or ()), f"{where}: state.obs_rms")


def _vec_normalize(document: Any, venv: VecEnv, where: str, training: bool = False) -> VecNormalize:
    """The ``VecNormalize`` of a :func:`_vec_normalize_state` document around ``venv``, checked (frozen unless
    ``training``)."""
    if not isinstance(document, dict) or document.get("format") != "sb3_policysearch.vec_normalize":
        raise ValueError(f"{where} is not a vec_normalize.json written by sb3_policysearch")
    try:
        state = decode(document.get("state"))
    except (KeyError, TypeError, ValueError, AttributeError, IndexError, RecursionError) as exc:
        raise ValueError(f"{where}: the state cannot be read ({type(exc).__name__}: {exc})") from exc
    _check_vec_normalize_state(state, venv, where)
    norm_reward = state.get("norm_reward", False)
    wrapped = VecNormalize(
        venv,
        training=training,
        norm_obs=state["norm_obs"],
        norm_reward=norm_reward if training else False,
        clip_obs=float(state["clip_obs"]),
        clip_reward=float(state["clip_reward"]),
        gamma=float(state["gamma"]),
        epsilon=float(state["epsilon"]),
        norm_obs_keys=state.get("norm_obs_keys"),
    )
    wrapped.obs_rms, wrapped.ret_rms = state["obs_rms"], state["ret_rms"]
    return wrapped


def extract_metrics(archive_path: str | pathlib.Path, folder: str | pathlib.Path) -> list[pathlib.Path]:
    """Unpack the monitor files and ``evaluations.npz`` of a ``train_eval_metrics.zip`` into ``folder``.

    Only plain names ending in ``.csv`` / ``.npz`` are written (no paths); the members' declared sizes are checked
    against :data:`METRICS_MAX_BYTES` and their number against :data:`METRICS_MAX_MEMBERS` before anything is
    unpacked, and each member is copied in bounded chunks, never beyond its declared size.

    :param archive_path: the zip.
    :param folder: where to write them.
    :return: the files written.
    :raises ValueError: naming the file, for a zip bomb or a file that is not a zip.
    """
    archive_path, folder = pathlib.Path(archive_path), pathlib.Path(folder)
    try:
        archive = zipfile.ZipFile(archive_path)
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{archive_path} is not a zip file") from exc
    written = []
    with archive:
        members = [
            info
            for info in archive.infolist()
            if pathlib.PurePosixPath(info.filename).name == info.filename and info.filename.endswith((".csv", ".npz"))
        ]
        if len(archive.infolist()) > METRICS_MAX_MEMBERS:
            raise ValueError(
                f"{archive_path} has {len(archive.infolist())} members; a metrics archive has at most "
                f"{METRICS_MAX_MEMBERS} (sb3_policysearch.hub.METRICS_MAX_MEMBERS)"
            )
        declared = sum(info.file_size for info in members)
        if declared > METRICS_MAX_BYTES:
            largest = max(members, key=lambda info: info.file_size)
            raise ValueError(
                f"{archive_path} unpacks to {declared} bytes ({largest.filename}: {largest.file_size}), more than "
                f"{METRICS_MAX_BYTES} (a zip bomb?; raise sb3_policysearch.hub.METRICS_MAX_BYTES if you trust it)"
            )
        for info in members:
            target = folder / info.filename
            left = info.file_size
            try:
                with archive.open(info) as source, open(target, "wb") as out:
                    while chunk := source.read(min(1 << 20, left + 1)):
                        left -= len(chunk)
                        if left < 0:
                            raise ValueError(f"{archive_path}: {info.filename} unpacks beyond its declared size")
                        out.write(chunk)
            except (zipfile.BadZipFile, zlib.error, EOFError) as exc:  # a CRC that fails, a truncated stream
                raise ValueError(f"{archive_path}: {info.filename} is corrupt or lies about its size ({exc})") from exc
            written.append(target)
    return written


def _model_card(algo: str, cls_name: str, env_id: str, repo_id: str, results: dict[str, Any], config: Any) -> str:
    import yaml

    hyperparameters = yaml.safe_dump(config, sort_keys=True) if config else "(library defaults)\n"
    return f"""
# **{cls_name}** agent playing **{env_id}**

A **{cls_name}** agent ([sb3_policysearch](https://github.com/sb3-policysearch/sb3_policysearch), policy search
for Stable-Baselines3) trained on **{env_id}** with the RL Zoo command line.
Mean return {results["mean_reward"]:.2f} +/- {results["std_reward"]:.2f} over {results["n_eval_episodes"]}
{"deterministic " if results["is_deterministic"] else ""}episodes.

## Usage

```python
from sb3_policysearch.hub import load_from_hub

model = load_from_hub("{repo_id}")  # restores from JSON and weights only: no code from the files runs
```

or into an RL Zoo log folder, then run it:

```bash
python -m sb3_policysearch.load_from_hub --algo {algo} --env {env_id} -orga {repo_id.split("/")[0]} -f logs/
python -m sb3_policysearch.enjoy --algo {algo} --env {env_id} -f logs/
```

## Training

```bash
python -m sb3_policysearch.train --algo {algo} --env {env_id} -f logs/
```

## Hyperparameters

```yaml
{hyperparameters}```
"""


def _record_video(model: BaseAlgorithm, env_id: str, path: pathlib.Path, length: int, env_kwargs: dict) -> None:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecVideoRecorder

    with tempfile.TemporaryDirectory() as folder:
        env = make_vec_env(env_id, n_envs=1, seed=0, env_kwargs={**env_kwargs, "render_mode": "rgb_array"})
        normalize = model.get_vec_normalize_env()
        if normalize is not None:
            env = load_vec_normalize_from(normalize, env)
        recorder = VecVideoRecorder(env, folder, lambda step: step == 0, video_length=length, name_prefix="replay")
        obs: Any = recorder.reset()
        state, starts = None, np.ones(1, dtype=bool)  # (time-indexed policies act on the step in the episode)
        for _ in range(length + 1):
            action, state = model.predict(obs, state=state, episode_start=starts, deterministic=True)
            obs, _, starts, _ = recorder.step(action)
        recorder.close()
        videos = sorted(pathlib.Path(folder).glob("*.mp4"))
        if not videos:
            raise RuntimeError("no video was written (does the env render rgb_array frames? set MUJOCO_GL=egl)")
        shutil.move(str(videos[0]), path)


def load_vec_normalize_from(source: VecNormalize, venv: VecEnv) -> VecNormalize:
    """A frozen copy of ``source``'s statistics around ``venv`` (for evaluation and videos).

    :param source: the training ``VecNormalize``.
    :param venv: the env to wrap.
    :return: the wrapped env.
    """
    return _vec_normalize(_vec_normalize_state(source), venv, "the training VecNormalize")


def package_to_hub(
    model: BaseAlgorithm,
    env_id: str,
    folder: str | pathlib.Path,
    algo: str | None = None,
    log_path: str | pathlib.Path | None = None,
    repo_id: str | None = None,
    n_eval_episodes: int = 10,
    deterministic: bool = True,
    video_length: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    seed: int = 0,
) -> pathlib.Path:
    """Write a model repository folder in the huggingface_sb3 / rl-zoo layout (nothing is uploaded).

    :param model: the trained model.
    :param env_id: its Gymnasium env id.
    :param folder: the repository folder (created; files of the same names are replaced).
    :param algo: zoo key (default: the class name lowercased).
    :param log_path: the rl-zoo run folder (``logs/<algo>/<env>_<n>``) whose config, args, monitor files and
        evaluations are packaged (default: none; the config is then empty).
    :param repo_id: ``organization/name`` quoted in the model card (default ``sb3-policysearch/{algo}-{env}``).
    :param n_eval_episodes: evaluation episodes for ``results.json`` and the card.
    :param deterministic: evaluate with deterministic actions.
    :param video_length: steps of ``replay.mp4`` (0: no video; MuJoCo needs ``MUJOCO_GL=egl`` headless).
    :param env_kwargs: keyword arguments of the env (default: the run's).
    :param seed: seed of the evaluation env.
    :return: the folder.
    """
    import yaml
    from huggingface_hub import metadata_eval_result, metadata_save
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    algo = algo or type(model).__name__.lower()
    name = model_name(algo, env_id)
    repo_id = repo_id or f"sb3-policysearch/{name}"
    out = pathlib.Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    model.save(out / f"{name}.zip")

    config: Any = {}
    args: Any = {}
    if log_path is not None:
        run = pathlib.Path(log_path)
        params = run / env_name(env_id)
        if (params / CONFIG_FILE).is_file():
            config = read_plain_yaml(params / CONFIG_FILE)
        if (params / ARGS_FILE).is_file():
            args = read_plain_yaml(params / ARGS_FILE)
        with zipfile.ZipFile(out / METRICS_FILE, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for item in sorted(run.glob("*.csv")) + sorted(run.glob("evaluations.npz")):
                archive.write(item, arcname=item.name)
    if not isinstance(config, dict):
        config = {}
    if not isinstance(args, dict):
        args = {}
    normalize = model.get_vec_normalize_env()
    if normalize is not None and not config.get("normalize"):
        # rl_zoo3's enjoy applies the statistics only when the config says so: without it, the shared model would
        # be scored on raw observations
        config = {
            **config,
            "normalize": {"norm_obs": bool(normalize.norm_obs), "norm_reward": bool(normalize.norm_reward)},
        }
    args.setdefault("env_kwargs", None)  # rl_zoo3's enjoy reads this key
    if env_kwargs is None:
        env_kwargs = args["env_kwargs"] or {}
    (out / CONFIG_FILE).write_text(yaml.safe_dump(config))
    (out / ARGS_FILE).write_text(yaml.safe_dump(args))
    (out / ENV_KWARGS_FILE).write_text(yaml.safe_dump(env_kwargs))

    eval_env: VecEnv = make_vec_env(env_id, n_envs=1, seed=seed, env_kwargs=env_kwargs)
    if (
        normalize is None
        and log_path is not None
        and (pathlib.Path(log_path) / env_name(env_id) / "vecnormalize.pkl").is_file()
    ):
        warnings.warn(
            f"the run {log_path} normalised observations, but the model has no VecNormalize env: load it with "
            "env=VecNormalize.load(...) first, or the packaged model is evaluated and shared without its statistics",
            stacklevel=2,
        )
    if normalize is not None:
        save_vec_normalize(normalize, out / VEC_NORMALIZE_JSON)
        normalize.save(str(out / VEC_NORMALIZE_PICKLE))
        eval_env = load_vec_normalize(out / VEC_NORMALIZE_JSON, eval_env)
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=n_eval_episodes, deterministic=deterministic)
    assert isinstance(mean, float) and isinstance(std, float)
    eval_env.close()
    results = {
        "mean_reward": float(mean),
        "std_reward": float(std),
        "is_deterministic": deterministic,
        "n_eval_episodes": n_eval_episodes,
        "eval_datetime": datetime.datetime.now().isoformat(),
    }
    (out / RESULTS_FILE).write_text(json.dumps(results))
    (out / "config.json").write_text(
        json.dumps({"algorithm": algo, "class": type(model).__name__, "env_id": env_id, "config": config})
    )
    if video_length > 0:
        _record_video(model, env_id, out / VIDEO_FILE, video_length, env_kwargs)
        with open(out / ".gitattributes", "a+") as attributes:
            attributes.seek(0)
            if "*.mp4" not in attributes.read():
                attributes.write("*.mp4 filter=lfs diff=lfs merge=lfs -text\n")

    metadata = {
        "library_name": "stable-baselines3",
        "tags": [env_id, "reinforcement-learning", "policy-search", "stable-baselines3", "sb3-policysearch", algo],
    }
    metadata.update(
        metadata_eval_result(
            model_pretty_name=type(model).__name__,
            task_pretty_name="reinforcement-learning",
            task_id="reinforcement-learning",
            metrics_pretty_name="mean_reward",
            metrics_id="mean_reward",
            metrics_value=f"{mean:.2f} +/- {std:.2f}",
            dataset_pretty_name=env_id,
            dataset_id=env_id,
        )
    )
    card = out / CARD_FILE
    card.write_text(_model_card(algo, type(model).__name__, env_id, repo_id, results, config))
    metadata_save(card, metadata)
    return out


def push_to_hub(
    folder: str | pathlib.Path,
    repo_id: str,
    token: str | None = None,
    commit_message: str = "Upload sb3_policysearch agent",
    private: bool = False,
) -> str:
    """Upload a folder written by :func:`package_to_hub` to the Hugging Face Hub (the repo is created if needed).

    :param folder: the repository folder.
    :param repo_id: ``organization/name``.
    :param token: Hub token (default: the logged-in one).
    :param commit_message: the commit message.
    :param private: create the repo private.
    :return: the URL of the commit.
    """
    from huggingface_hub import HfApi

    path = pathlib.Path(folder)
    if not any(path.glob("*.zip")):
        raise ValueError(f"{folder} holds no model zip: write it with package_to_hub first")
    api = HfApi(token=token)
    api.create_repo(repo_id=repo_id, private=private, exist_ok=True)
    info = api.upload_folder(repo_id=repo_id, folder_path=str(path), commit_message=commit_message)
    return str(getattr(info, "commit_url", info))


def fetch_file(
    repo_id: str, filename: str, revision: str | None, cache_dir: str | None, required: bool = True
) -> pathlib.Path | None:
    """A file of a model repository: from a local folder, else the hub (or its cache, e.g. with HF_HUB_OFFLINE=1).

    :param repo_id: ``organization/name`` or a local folder.
    :param filename: the file.
    :param revision: git revision.
    :param cache_dir: hub cache folder.
    :param required: raise when it is missing (else return None).
    :return: the local path.
    """
    local = pathlib.Path(repo_id)
    if local.is_dir():
        path = local / filename
        if path.is_file():
            return path
        if required:
            raise FileNotFoundError(f"{filename} is not in the folder {repo_id}")
        return None
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import EntryNotFoundError, LocalEntryNotFoundError

    try:
        return pathlib.Path(hf_hub_download(repo_id, filename, revision=revision, cache_dir=cache_dir))
    except (EntryNotFoundError, LocalEntryNotFoundError) as exc:
        # the hub's "entry not found" (and, offline, "not in the cache") for optional files
        if required:
            raise FileNotFoundError(f"{filename} of {repo_id} is neither on the hub nor in the local cache") from exc
        return None


def load_from_hub(
    repo_id: str,
    filename: str | None = None,
    algo: str | type[BaseAlgorithm] | None = None,
    env: GymEnv | None = None,
    revision: str | None = None,
    cache_dir: str | None = None,
    trust_remote_code: bool = False,
    device: str = "auto",
    **kwargs: Any,
) -> BaseAlgorithm:
    """Load a model from a Hub repository (or its local cache, e.g. with ``HF_HUB_OFFLINE=1``, or a local folder)
    through :func:`load_checkpoint`: no code from the files runs unless ``trust_remote_code=True``.

    :param repo_id: ``organization/{algo}-{env}``, or a local folder in the same layout.
    :param filename: the model zip (default: ``{repo name}.zip``).
    :param algo: the algorithm class or name (default: the checkpoint's).
    :param env: the env to run on; wrapped with the repository's ``vec_normalize.json`` statistics when present.
    :param revision: a git revision of the repository.
    :param cache_dir: the hub cache folder (default: huggingface_hub's).
    :param trust_remote_code: allow checkpoints that need unpickling.
    :param device: torch device.
    :param kwargs: passed to :func:`load_checkpoint`.
    :return: the model.
    """
    filename = filename or f"{pathlib.PurePosixPath(repo_id.rstrip('/')).name}.zip"
    checkpoint = fetch_file(repo_id, filename, revision, cache_dir)
    assert checkpoint is not None
    stats = fetch_file(repo_id, VEC_NORMALIZE_JSON, revision, cache_dir, required=False)
    if env is not None and stats is not None:
        from stable_baselines3.common.vec_env import DummyVecEnv

        venv = env if isinstance(env, VecEnv) else DummyVecEnv([lambda: env])  # type: ignore[list-item, return-value]
        env = load_vec_normalize(stats, venv)
    elif stats is not None:
        warnings.warn(
            f"{repo_id} normalises observations ({VEC_NORMALIZE_JSON}): pass env= to load_from_hub to apply them",
            stacklevel=2,
        )
    return load_checkpoint(checkpoint, algo=algo, env=env, device=device, trust_remote_code=trust_remote_code, **kwargs)
