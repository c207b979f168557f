"""Checkpoints: the writer (SB3's zip plus the pickle-free state) and the loader that reads it back without
running code from the file.

- :func:`save_with_state` is what every algorithm's ``save`` calls: SB3's entries plus :data:`STATE_ENTRY`, the
  attributes in the typed JSON encoding of :mod:`sb3_policysearch.common.safe_state`.
- :func:`load_checkpoint` restores a model from that state and the ``.pth`` weights, and refuses to unpickle
  anything unless the caller opts in (``trust_remote_code=True``). It also loads the zips of SB3's own PPO, A2C,
  SAC, TD3 and DQN pickle-free, from the plain JSON and the readable fields of their ``data`` entry. Every read is
  bounded: entry sizes are capped before reading, JSON nesting and weights containers are bounded, and the model
  the state declares is compared with the weights' shapes on the meta device before anything is allocated.

Both need only the core install (no pyyaml, no huggingface_hub); :mod:`sb3_policysearch.hub` re-exports them.
"""

from __future__ import annotations

import contextlib
import decimal
import io
import json
import os
import pathlib
import re
import secrets
import warnings
import zipfile
from collections.abc import Sized
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import A2C, DQN, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.buffers import DictReplayBuffer, DictRolloutBuffer, ReplayBuffer, RolloutBuffer
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import open_path, recursive_setattr
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import (
    ConstantSchedule,
    FloatSchedule,
    LinearSchedule,
    check_for_correct_spaces,
    get_device,
)
from torch.overrides import TorchFunctionMode

from sb3_policysearch.common.padding import ActiveRolloutBuffer
from sb3_policysearch.common.safe_state import (
    FORMAT,
    FORMAT_VERSION,
    STATE_ENTRY,
    UnencodableError,
    check_nesting,
    decode,
    encode,
    resolve_class,
    shadows_class_member,
)
from sb3_policysearch.registry import get_algorithm
from sb3_policysearch.version import __version__

__all__ = [
    "MAX_JSON_ENTRY_BYTES",
    "MAX_SPACE_BYTES",
    "MAX_WEIGHTS_BYTES",
    "SB3_ALGORITHMS",
    "CheckpointTooLargeError",
    "UnsafeCheckpointError",
    "atomic_write",
    "load_checkpoint",
    "read_state_entry",
    "save_with_state",
    "state_entry",
]

#: attributes that ``_setup_model`` rebuilds from the others
_REBUILT = ("lr_schedule",)


class UnsafeCheckpointError(ValueError):
    """Loading the checkpoint would unpickle (run code from) the file."""


def _saved_attributes(model: BaseAlgorithm, exclude: Any, include: Any) -> dict[str, Any]:
    """The attributes SB3's ``save`` writes to the ``data`` entry (same exclusion rules)."""
    data = model.__dict__.copy()
    excluded = set(exclude or ()).union(model._excluded_save_params())
    if include is not None:
        excluded = excluded.difference(include)
    state_dicts, torch_variables = model._get_torch_save_params()
    excluded.update(name.split(".")[0] for name in state_dicts + torch_variables)
    for name in excluded:
        data.pop(name, None)
    return data


def state_entry(model: BaseAlgorithm, algorithm: str, exclude: Any = None, include: Any = None) -> dict[str, Any]:
    """The JSON document of :data:`STATE_ENTRY` for ``model``.

    :param model: the algorithm.
    :param algorithm: its registry name.
    :param exclude: attribute names not to save (as in ``save``).
    :param include: attribute names to save in addition.
    :return: ``{"format", "version", "algorithm", "attributes", "unencoded"}``.
    """
    attributes, unencoded = {}, {}
    for name, value in _saved_attributes(model, exclude, include).items():
        if name in _REBUILT:
            continue
        try:
            attributes[name] = encode(value)
        except UnencodableError as exc:
            unencoded[name] = str(exc)
    return {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "sb3_policysearch": __version__,
        "algorithm": algorithm,
        "class": type(model).__name__,
        "attributes": attributes,
        "unencoded": unencoded,
    }


def save_with_state(model: BaseAlgorithm, path: Any, exclude: Any = None, include: Any = None) -> None:
    """SB3's ``save`` plus the pickle-free :data:`STATE_ENTRY` (SB3's ``load`` reads the zip as before).

    A path is written atomically: the zip goes to a temporary file beside the target, is flushed to disk, and
    replaces the target in one ``os.replace``. An interrupted or failed save (SIGINT, a full disk) leaves the
    previous checkpoint as it was and no temporary file behind.

    :param model: the algorithm.
    :param path: file path (``.zip`` added when it has no suffix, as SB3 does) or a writable buffer.
    :param exclude: attribute names not to save.
    :param include: attribute names to save in addition.
    """
    buffer = io.BytesIO()
    BaseAlgorithm.save(model, buffer, exclude=exclude, include=include)
    document = state_entry(model, type(model).__name__.lower(), exclude, include)

    def write(file: Any) -> None:
        with zipfile.ZipFile(buffer) as source, zipfile.ZipFile(file, mode="w") as target:
            target.writestr(STATE_ENTRY, json.dumps(document, allow_nan=False))
            for info in source.infolist():
                target.writestr(info, source.read(info.filename))

    if isinstance(path, (str, pathlib.Path)):
        target = pathlib.Path(path)
        if target.suffix == "":
            target = target.with_name(target.name + ".zip")
        atomic_write(target, write)
    else:
        write(path)


def atomic_write(target: pathlib.Path, write: Any) -> None:
    """Write ``target`` through ``write(file)`` on a temporary file beside it, then replace it atomically.

    :param target: the file to (over)write; its folder is created when missing.
    :param write: called with the open binary temporary file.
    """
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.is_dir():
        raise IsADirectoryError(f"cannot save to {target}: it is a folder")
    temporary = None
    try:
        # (the name is known before the file exists: an interrupt between the two, as inside tempfile.mkstemp,
        # would otherwise leave a temporary file that nothing removes)
        for _ in range(100):
            temporary = target.parent / f".{target.name}.{secrets.token_hex(8)}.tmp"
            try:
                fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o600)
                break
            except FileExistsError:  # (another file's name: not ours to remove)
                temporary = None
        else:
            raise FileExistsError(f"no free temporary name beside {target}")
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        mode = target.stat().st_mode & 0o777 if target.exists() else 0o666 & ~_umask()
        os.chmod(temporary, mode)
        os.replace(temporary, target)
    except BaseException:
        if temporary is not None:
            with contextlib.suppress(OSError):
                os.unlink(temporary)
        raise


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


# ---------------------------------------------------------------------------------------------------- bounded reads
#: cap on the uncompressed size of a JSON entry (the pickle-free state, SB3's ``data``)
MAX_JSON_ENTRY_BYTES = 64 * 2**20
#: cap on the uncompressed size of all ``.pth`` weights entries together
MAX_WEIGHTS_BYTES = 2**30
#: cap on the bytes of each array (elements x itemsize) of a space rebuilt from SB3's readable fields, before its
#: bounds are allocated (a Box of 2**24 float32)
MAX_SPACE_BYTES = 2**26
#: caps on the containers of a weights entry, counted with multiplicity (pickle's memo lets one list be referenced
#: many times, and torch's ``Optimizer.load_state_dict`` copies recursively: 2**depth copies)
MAX_TENSOR_TREE_NODES = 200_000
MAX_TENSOR_TREE_DEPTH = 32


class CheckpointTooLargeError(ValueError):
    """An entry of the checkpoint is larger than the loader's cap (``max_entry_bytes`` raises it)."""


def _read_entry(archive: zipfile.ZipFile, name: str, limit: int, kind: str) -> bytes:
    """The bytes of entry ``name``, refused when its declared size, or what it really inflates to, exceeds
    ``limit`` (the reader stops at ``limit + 1`` bytes: a lying header does not make it read more)."""
    info = archive.getinfo(name)
    message = (
        f"the checkpoint's entry {name!r} is {{}} bytes uncompressed, over the cap of {limit} bytes for {kind}; "
        f"pass max_entry_bytes= to load_checkpoint (or raise sb3_policysearch.common.checkpoint."
        f"{'MAX_JSON_ENTRY_BYTES' if kind == 'JSON entries' else 'MAX_WEIGHTS_BYTES'}) if you trust its source"
    )
    if info.file_size > limit:
        raise CheckpointTooLargeError(message.format(info.file_size))
    try:
        with archive.open(info) as file:
            raw = file.read(limit + 1)
    except (zipfile.BadZipFile, OSError, EOFError, NotImplementedError, RuntimeError) as exc:
        raise ValueError(f"the checkpoint's entry {name!r} cannot be read ({exc})") from exc
    if len(raw) > limit:
        raise CheckpointTooLargeError(message.format(f"more than {limit} (its header declares {info.file_size})"))
    return raw


def _parse_json(raw: bytes, name: str) -> Any:
    """JSON from an entry, with every failure (encoding, syntax, nesting, huge ints) a ValueError naming it."""
    try:
        document = json.loads(raw.decode("utf-8"))
    except RecursionError as exc:
        raise ValueError(f"the checkpoint's {name} entry is nested too deeply to be read") from exc
    except (UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"the checkpoint's {name} entry is corrupted (not valid JSON: {exc})") from exc
    check_nesting(document, f"the checkpoint's {name} entry")
    return document


def read_state_entry(archive: zipfile.ZipFile, max_bytes: int = MAX_JSON_ENTRY_BYTES) -> dict[str, Any] | None:
    """The JSON document of :data:`STATE_ENTRY`, or None when the zip has none.

    :param archive: the open checkpoint.
    :param max_bytes: cap on the entry's uncompressed size.
    :return: the document.
    :raises ValueError: when the entry is too large, not valid JSON, nested too deeply, or of another format or
        version.
    """
    if STATE_ENTRY not in archive.namelist():
        return None
    document = _parse_json(_read_entry(archive, STATE_ENTRY, max_bytes, "JSON entries"), STATE_ENTRY)
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ValueError(f"the checkpoint's {STATE_ENTRY} entry is not an {FORMAT} document")
    if document.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"the checkpoint's state has format version {str(document.get('version'))[:20]}; this sb3_policysearch "
            f"reads version {FORMAT_VERSION}: install the sb3_policysearch version that wrote it "
            f"({str(document.get('sb3_policysearch'))[:20]})"
        )
    for key, kind in (("attributes", dict), ("unencoded", dict), ("algorithm", str)):
        if not isinstance(document.get(key, kind()), kind):
            raise ValueError(f"the checkpoint's {STATE_ENTRY} entry: {key!r} is not a {kind.__name__}")
    return document


def _check_tensor_archive(raw: bytes, name: str) -> None:
    """A ``.pth`` entry must be torch's zip format with stored (uncompressed) records that fit in its bytes: no
    legacy format (whose headers declare storage sizes) and no compressed record (a second zip bomb)."""
    try:
        with zipfile.ZipFile(io.BytesIO(raw)) as inner:
            records = inner.infolist()
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise ValueError(
            f"the weights entries are not plain tensor files: {name!r} is not in torch's zip format ({exc})"
        ) from exc
    if any(r.compress_type != zipfile.ZIP_STORED for r in records) or sum(r.file_size for r in records) > len(raw):
        raise ValueError(
            f"the weights entries are not plain tensor files: {name!r} holds compressed records or records larger "
            "than itself"
        )


def _check_tensor_tree(value: Any, name: str) -> None:
    """Bound a loaded weights object: containers visited with multiplicity (shared references count each time
    they are reached, as torch's recursive copies reach them), depth, and tensors that claim more elements than
    their storage holds (expanded views)."""
    stack: list[tuple[Any, int]] = [(value, 0)]
    visits = 0
    while stack:
        item, depth = stack.pop()
        visits += 1
        if visits > MAX_TENSOR_TREE_NODES or depth > MAX_TENSOR_TREE_DEPTH:
            raise ValueError(
                f"the weights entry {name!r} holds containers nested deeper than {MAX_TENSOR_TREE_DEPTH} levels or "
                f"more than {MAX_TENSOR_TREE_NODES} values (counting shared references each time): not a state dict"
            )
        if isinstance(item, dict):
            stack.extend((v, depth + 1) for pair in item.items() for v in pair)
        elif isinstance(item, (list, tuple)):
            stack.extend((v, depth + 1) for v in item)
        elif isinstance(item, th.Tensor):
            if item.layout != th.strided or item.is_meta:  # (a sparse tensor has no strides: NotImplementedError)
                raise ValueError(
                    f"the weights entry {name!r} holds a {'meta' if item.is_meta else item.layout} tensor of shape "
                    f"{tuple(item.shape)}: a state dict holds dense tensors with data only"
                )
            needed = item.numel() * item.element_size()
            if needed and (min(item.stride(), default=1) <= 0 or needed > item.untyped_storage().nbytes()):
                raise ValueError(
                    f"the weights entry {name!r} holds a tensor of shape {tuple(item.shape)} whose data is not stored "
                    f"({item.untyped_storage().nbytes()} bytes for {needed}): not a plain tensor"
                )


def _read_weights(
    archive: zipfile.ZipFile, device: str | th.device, limit: int
) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """SB3's ``.pth`` entries (as ``load_from_zip_file``: state dicts by name, and the pytorch variables), each
    read within the remaining byte budget, checked as torch's zip format and loaded with ``weights_only=True``."""
    device = get_device(device)
    params: dict[str, Any] = {}
    variables = None
    budget = limit
    for name in archive.namelist():
        if os.path.splitext(name)[1] != ".pth":
            continue
        raw = _read_entry(archive, name, budget, "the weights (all .pth entries together)")
        budget -= len(raw)
        _check_tensor_archive(raw, name)
        try:
            value = th.load(io.BytesIO(raw), map_location=device, weights_only=True)
        except Exception as exc:  # torch's weights_only unpickler refuses anything but tensors and containers
            raise ValueError(f"the weights entries are not plain tensor files: {name!r} ({exc})") from exc
        _check_tensor_tree(value, name)
        if name in ("pytorch_variables.pth", "tensors.pth"):
            if not isinstance(value, dict):
                raise ValueError(f"the weights entry {name!r} is not a dict of tensors")
            variables = value
        else:
            if not isinstance(value, dict):
                raise ValueError(f"the weights entry {name!r} is not a state dict")
            params[os.path.splitext(name)[0]] = value
    return params, variables


# ------------------------------------------------------------------------------------ declared shapes vs weights
class _KeepMeta(TorchFunctionMode):
    """Under ``torch.device("meta")``: moving a meta tensor to a device keeps it on meta (SB3's constructors call
    ``.to(device)``), so that a policy is built with shapes only and no memory."""

    def __torch_function__(self, func: Any, types: Any, args: Any = (), kwargs: Any = None) -> Any:
        if func is th.Tensor.to and args and isinstance(args[0], th.Tensor) and args[0].is_meta:
            return args[0]
        return func(*args, **(kwargs or {}))


def _constant_schedule(_: float) -> float:
    return 1e-3


def _check_declared_model(cls: type[BaseAlgorithm], data: dict[str, Any], params: dict[str, Any]) -> None:
    """Build the policy the state declares on the meta device (shapes, no memory) and compare its state dict with
    the weights entry ``policy.pth`` before anything real is built: a declared ``net_arch`` or space size that the
    weights do not have is refused here instead of being allocated."""
    weights = params.get("policy")
    if not isinstance(weights, dict) or not all(isinstance(v, th.Tensor) for v in weights.values()):
        raise ValueError("the checkpoint has no policy.pth weights entry holding a state dict of tensors")
    policy_class, kwargs = data.get("policy_class"), dict(data.get("policy_kwargs") or {})
    if not (isinstance(policy_class, type) and issubclass(policy_class, BasePolicy)):
        raise ValueError(f"the checkpoint's policy_class {policy_class!r} is not an SB3 policy class")
    kwargs.pop("device", None)
    layers = kwargs.get("net_arch")
    widths = [layers] if isinstance(layers, int) else list(layers or ()) if not isinstance(layers, dict) else []
    if isinstance(layers, dict):
        widths = [w for v in layers.values() for w in (v if isinstance(v, list) else [v])]
    declared_layers = len(widths) + (kwargs.get("n_critics", 0) if type(kwargs.get("n_critics")) is int else 0)
    extractor_kwargs = kwargs.get("features_extractor_kwargs")
    if isinstance(extractor_kwargs, dict):  # a features extractor's layer lists (MeanEmbeddingExtractor's embed_arch)
        declared_layers += sum(
            len(v) for v in extractor_kwargs.values() if isinstance(v, Sized) and not isinstance(v, (str, bytes, dict))
        )
    if declared_layers > len(weights):  # a module per layer: refuse before building a million of them
        raise ValueError(
            f"the checkpoint's policy_kwargs declare {declared_layers} layers (net_arch / n_critics / the features "
            "extractor's), and the weights "
            f"entry 'policy.pth' holds only {len(weights)} tensors"
        )
    if issubclass(cls, OnPolicyAlgorithm):
        kwargs["use_sde"] = data.get("use_sde", False)
    described = f"{policy_class.__name__} for {data.get('observation_space')} -> {data.get('action_space')}"
    try:
        with th.device("meta"), _KeepMeta():
            policy = policy_class(data["observation_space"], data["action_space"], _constant_schedule, **kwargs)
            declared = {k: tuple(v.shape) for k, v in policy.state_dict().items()}
    except Exception as exc:  # the constructor's own checks of a state read from a file
        raise ValueError(f"the checkpoint's state does not describe a buildable model ({described}: {exc!r})") from exc
    stored = {k: tuple(v.shape) for k, v in weights.items()}
    for key in sorted(set(declared) | set(stored)):
        if declared.get(key) != stored.get(key):
            raise ValueError(
                f"the checkpoint's weights do not fit the model its state declares ({described}, policy_kwargs "
                f"{str(data.get('policy_kwargs'))[:120]}): {key!r} is {stored.get(key, 'missing')} in the weights "
                f"entry 'policy.pth' and {declared.get(key, 'absent')} in the declared model"
            )


# ----------------------------------------------------------------------------------------------- SB3's own zips
#: SB3's algorithms whose zips load pickle-free (a fixed map: nothing is imported because of a file)
SB3_ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"a2c": A2C, "dqn": DQN, "ppo": PPO, "sac": SAC, "td3": TD3}
#: entries of SB3's ``data`` that ``_setup_model`` rebuilds from plain ones
_SB3_REBUILT = frozenset(
    {"lr_schedule", "exploration_schedule"}
    | {f"{part}batch_norm_stats{target}" for part in ("", "actor_", "critic_") for target in ("", "_target")}
)
#: pickled entries that only continued training reads: reset to the constructor's default (with a warning)
_SB3_TRAINING_ONLY = frozenset(
    {
        "_last_obs",
        "_last_episode_starts",
        "_last_original_obs",
        "ep_info_buffer",
        "ep_success_buffer",
        "train_freq",
        "action_noise",
    }
)
_SB3_BUFFERS = {
    "rollout_buffer_class": (RolloutBuffer, DictRolloutBuffer, ActiveRolloutBuffer),
    "replay_buffer_class": (ReplayBuffer, DictReplayBuffer),
}
_SB3_SCHEDULES = ("learning_rate", "clip_range", "clip_range_vf")
_SPACE_TYPES = {
    "<class 'gymnasium.spaces.box.Box'>": spaces.Box,
    "<class 'gymnasium.spaces.discrete.Discrete'>": spaces.Discrete,
    "<class 'gymnasium.spaces.multi_discrete.MultiDiscrete'>": spaces.MultiDiscrete,
    "<class 'gymnasium.spaces.multi_binary.MultiBinary'>": spaces.MultiBinary,
    "<class 'gymnasium.spaces.dict.Dict'>": spaces.Dict,
    "<class 'gymnasium.spaces.tuple.Tuple'>": spaces.Tuple,
}
_FUNCTION_REPR = re.compile(r"<function ([A-Za-z_][\w.]*)\.[A-Za-z_]\w* at 0x[0-9a-fA-F]+>")
_CLASS_REPR = re.compile(r"<class '([A-Za-z_][\w.]*)'>")
_FLOAT = r"(-?(?:\d+(?:\.\d*)?(?:e[-+]?\d+)?|inf|nan))"
_SCHEDULE_REPRS = {
    "ConstantSchedule": re.compile(rf"ConstantSchedule\(val={_FLOAT}\)"),
    "LinearSchedule": re.compile(rf"LinearSchedule\(start={_FLOAT}, end={_FLOAT}, end_fraction={_FLOAT}\)"),
}
_INT_TOKEN = re.compile(r"-?\d{1,20}")
_FLOAT_TOKEN = re.compile(r"-?(?:\d+\.?\d*(?:e[-+]\d+)?|inf|nan)")
#: numpy's default print options, under which SB3 wrote the readable fields
_PRINT_DEFAULTS: dict[str, Any] = {
    "precision": 8,
    "threshold": 1000,
    "edgeitems": 3,
    "linewidth": 75,
    "suppress": False,
    "nanstr": "nan",
    "infstr": "inf",
    "sign": "-",
    "floatmode": "maxprec",
    "legacy": False,
    "formatter": None,
}


#: attributes never taken from a file: where training writes (logs) is the caller's choice; the model keeps the
#: constructor's defaults unless the caller passes them (``custom_objects`` or keyword arguments)
_NOT_FROM_FILE = frozenset({"tensorboard_log", "_custom_logger", "_logger"})
#: attributes SB3's constructor sets only when it is given an env
_ENV_ATTRIBUTES = frozenset({"observation_space", "action_space", "n_envs"})


class _NotExact(ValueError):
    """The readable fields do not determine the value exactly."""


def _refuse(entry: str, reason: str) -> UnsafeCheckpointError:
    return UnsafeCheckpointError(
        f"SB3's data entry {entry!r} is stored only pickled and {reason}; pass it with custom_objects="
        f"{{{entry!r}: ...}}, or trust_remote_code=True if you trust the file's source"
    )


def _readable(obj: Any) -> dict[str, Any]:
    """The first-level fields SB3's ``data_to_json`` writes beside a pickled object (JSON values, else ``str``)."""
    fields = {}
    with np.printoptions(**_PRINT_DEFAULTS):
        for key, value in vars(obj).items():
            try:
                fields[key] = json.loads(json.dumps(value))
            except (TypeError, ValueError):
                fields[key] = str(value)
    return fields


def _identify_class(blob: dict[str, Any], candidates: Any, entry: str) -> type:
    """The one of ``candidates`` that the pickled class ``blob`` describes: its ``__module__`` field and the owner
    of the methods listed in its readable fields (``<function Owner.method at 0x...>``)."""
    owners = {m.group(1) for v in blob.values() if isinstance(v, str) and (m := _FUNCTION_REPR.fullmatch(v))}
    module = blob.get("__module__")
    for candidate in candidates:
        if owners == {candidate.__qualname__} and module == candidate.__module__:
            return candidate
    name = f"{module}.{'/'.join(sorted(owners))}" if owners else "an unnamed class"
    raise _refuse(entry, f"names {name[:120]}, which is not one of {', '.join(c.__name__ for c in candidates)}")


def _token_is_exact(token: str, value: Any, dtype: np.dtype) -> bool:
    """Whether ``token`` (numpy's print of ``value`` at its default precision, 8 digits) identifies the value: no
    neighbour of it in ``dtype`` rounds to the same token."""
    if dtype.kind != "f" or not np.isfinite(value):
        return True
    mantissa, _, exponent = token.partition("e")
    half = decimal.Decimal(5).scaleb(int(exponent or 0) - _PRINT_DEFAULTS["precision"] - 1)
    shown = decimal.Decimal(mantissa).scaleb(int(exponent or 0))
    for direction in (-np.inf, np.inf):
        neighbour = np.nextafter(value, dtype.type(direction), dtype=dtype)
        if np.isfinite(neighbour) and abs(decimal.Decimal(float(neighbour)) - shown) <= half:
            return False
    return True


def _parse_array(text: Any, short: Any, dtype: np.dtype, shape: tuple[int, ...], entry: str) -> np.ndarray:
    """An array from numpy's print of it (or from gymnasium's ``low_repr`` scalar when the print is summarised)."""
    count = int(np.prod(shape, dtype=np.int64))
    pattern = _INT_TOKEN if dtype.kind in "iu" else _FLOAT_TOKEN
    if not isinstance(text, str):
        raise ValueError(f"SB3's data entry {entry!r}: an array field is {type(text).__name__}, not numpy's print")
    if "..." in text:
        if not (isinstance(short, str) and pattern.fullmatch(short)):
            raise _NotExact("its bounds are printed summarised")
        return np.full(shape, dtype.type(short), dtype=dtype)  # gymnasium's scalar print is exact
    tokens = text.replace("[", " ").replace("]", " ").split()
    if len(tokens) != count or count > _PRINT_DEFAULTS["threshold"] or not all(map(pattern.fullmatch, tokens)):
        raise ValueError(f"SB3's data entry {entry!r}: {text[:80]!r} is not numpy's print of {count} values")
    if dtype.kind in "iu":
        ints = [int(t) for t in tokens]
        info = np.iinfo(dtype)
        if ints and not info.min <= min(ints) <= max(ints) <= info.max:
            raise ValueError(f"SB3's data entry {entry!r}: values out of the range of {dtype}")
        return np.array(ints, dtype=dtype).reshape(shape)
    with np.errstate(over="ignore"):
        values = np.array([np.float64(t) for t in tokens]).astype(dtype).reshape(shape)
    if not all(_token_is_exact(t, v, dtype) for t, v in zip(tokens, values.ravel(), strict=True)):
        raise _NotExact(f"its {dtype} bounds are printed with {_PRINT_DEFAULTS['precision']} digits, fewer than exact")
    return values


def _plain_dtype(blob: dict[str, Any], entry: str, kinds: str) -> np.dtype:
    name = blob.get("dtype")
    if not (isinstance(name, str) and name.isidentifier()):
        raise ValueError(f"SB3's data entry {entry!r}: dtype {str(name)[:40]!r} is not a numpy dtype name")
    try:
        dtype = np.dtype(name)
    except TypeError as exc:
        raise ValueError(f"SB3's data entry {entry!r}: {name!r} is not a numpy dtype") from exc
    if dtype.kind not in kinds or dtype.itemsize > 8:  # (float128: no space of SB3's policies has it)
        raise ValueError(f"SB3's data entry {entry!r}: dtype {dtype} is not one a space of its kind has")
    return dtype


def _shape(blob: dict[str, Any], entry: str, itemsize: int) -> tuple[int, ...]:
    shape = blob.get("_shape")
    if not (isinstance(shape, list) and len(shape) <= 32 and all(type(n) is int and n >= 0 for n in shape)):
        raise ValueError(f"SB3's data entry {entry!r}: _shape {str(shape)[:40]} is not a list of non-negative ints")
    count = 1
    for n in shape:
        count *= n
    if count * itemsize > MAX_SPACE_BYTES:
        raise ValueError(
            f"SB3's data entry {entry!r} declares a space of {count} elements of {itemsize} bytes, over the cap of "
            f"{MAX_SPACE_BYTES} bytes (sb3_policysearch.common.checkpoint.MAX_SPACE_BYTES)"
        )
    return tuple(shape)


def _int_field(blob: dict[str, Any], key: str, entry: str) -> int:
    value = blob.get(key)
    if not (isinstance(value, str) and _INT_TOKEN.fullmatch(value)):
        raise ValueError(f"SB3's data entry {entry!r}: {key!r} is {str(value)[:40]!r}, not an int")
    return int(value)


def _space_from_fields(kind: type, blob: dict[str, Any], entry: str) -> spaces.Space:
    if kind is spaces.Box:
        dtype = _plain_dtype(blob, entry, "iuf")
        shape = _shape(blob, entry, dtype.itemsize)
        low = _parse_array(blob.get("low"), blob.get("low_repr"), dtype, shape, entry)
        high = _parse_array(blob.get("high"), blob.get("high_repr"), dtype, shape, entry)
        return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    if kind is spaces.Discrete:
        dtype = _plain_dtype(blob, entry, "iu")
        return spaces.Discrete(_int_field(blob, "n", entry), start=_int_field(blob, "start", entry), dtype=dtype)
    if kind is spaces.MultiDiscrete:
        dtype = _plain_dtype(blob, entry, "iu")
        shape = _shape(blob, entry, dtype.itemsize)
        nvec = _parse_array(blob.get("nvec"), None, dtype, shape, entry)
        start = _parse_array(blob.get("start"), None, dtype, shape, entry)
        return spaces.MultiDiscrete(nvec, dtype=dtype, start=start)
    if kind is spaces.MultiBinary:
        n, shape = blob.get("n"), _shape(blob, entry, 1)
        if not (type(n) is int or (isinstance(n, list) and all(type(k) is int for k in n))):
            raise ValueError(f"SB3's data entry {entry!r}: n {str(n)[:40]!r} is not an int or a list of ints")
        return spaces.MultiBinary(n if type(n) is int else shape)
    raise _NotExact(f"a {kind.__name__} space is not rebuilt from its printed fields")


def _matches(space: spaces.Space, blob: dict[str, Any]) -> bool:
    """Whether ``space`` has exactly the readable fields SB3 stored (its RNG state aside)."""
    if isinstance(space, spaces.Box) and (blob.get("low_repr") is not None or blob.get("high_repr") is not None):
        repr(space)  # gymnasium fills low_repr/high_repr when the space is printed
    ours = _readable(space)
    stored = {k: v for k, v in blob.items() if not k.startswith(":") and k != "_np_random"}
    ours.pop("_np_random", None)
    for key in ("low_repr", "high_repr"):
        if stored.get(key) is None:
            stored.pop(key, None)
            ours.pop(key, None)
    return ours == stored


def _rebuild_space(blob: dict[str, Any], entry: str, env_space: spaces.Space | None) -> spaces.Space:
    """A space from SB3's readable fields, exact or refused; with an env, the env's space when it matches them."""
    kind = _SPACE_TYPES.get(str(blob.get(":type:")))
    if kind is None:
        raise _refuse(entry, f"is a {str(blob.get(':type:'))[:80]}, not a Gymnasium space this loader rebuilds")
    try:
        space = _space_from_fields(kind, blob, entry)
        if not _matches(space, blob):
            raise ValueError(f"SB3's data entry {entry!r}: the rebuilt space does not print as the stored one")
        return space
    except _NotExact as exc:
        if env_space is not None and type(env_space) is kind and _matches(env_space, blob):
            return env_space
        raise _refuse(entry, f"cannot be rebuilt exactly ({exc}): pass env= whose {entry} prints the same") from exc
    except (TypeError, AssertionError, OverflowError) as exc:  # gymnasium's own checks
        raise ValueError(f"SB3's data entry {entry!r} is not a valid {kind.__name__} space ({exc})") from exc


def _float_field(blob: dict[str, Any], key: str, entry: str) -> float:
    value = blob.get(key)
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise _refuse(entry, f"has no number {key!r}")
    return float(value)


def _rebuild_schedule(blob: dict[str, Any], entry: str) -> Any:
    """SB3's schedules (and rl_zoo3's linear one) from their readable fields; a function is refused."""
    kind = str(blob.get(":type:"))
    if kind == "<class 'stable_baselines3.common.utils.ConstantSchedule'>":
        return ConstantSchedule(_float_field(blob, "val", entry))
    if kind == "<class 'stable_baselines3.common.utils.LinearSchedule'>":
        return LinearSchedule(*(_float_field(blob, k, entry) for k in ("start", "end", "end_fraction")))
    if kind == "<class 'rl_zoo3.utils.SimpleLinearSchedule'>":
        value = _float_field(blob, "initial_value", entry)
        encoded = {"initial_value": value}
        return decode({"__t__": "object", "type": "rl_zoo3.utils:SimpleLinearSchedule", "attributes": encoded})
    if kind == "<class 'stable_baselines3.common.utils.FloatSchedule'>":
        text = blob.get("value_schedule")
        for name, pattern in _SCHEDULE_REPRS.items():
            match = pattern.fullmatch(text) if isinstance(text, str) else None
            if match:
                values = [float(v) for v in match.groups()]
                inner = ConstantSchedule(*values) if name == "ConstantSchedule" else LinearSchedule(*values)
                if repr(inner) == text:
                    return FloatSchedule(inner)
    raise _refuse(entry, f"is a {kind[:80]} that this loader does not rebuild from its fields")


def _rebuild_policy_kwargs(blob: dict[str, Any]) -> dict[str, Any]:
    """``policy_kwargs`` pickled because it holds classes: JSON fields as they are, ``<class '...'>`` fields as the
    torch / SB3 classes they name (resolved without importing anything); anything else is refused."""
    if blob.get(":type:") != "<class 'dict'>":
        raise _refuse("policy_kwargs", "is not a dict")
    kwargs: dict[str, Any] = {}
    for key, value in blob.items():
        if key.startswith(":"):
            continue
        match = _CLASS_REPR.fullmatch(value) if isinstance(value, str) else None
        if match:
            module, _, name = match.group(1).rpartition(".")
            try:
                kwargs[key] = resolve_class(f"{module}:{name}")
            except ValueError as exc:
                raise _refuse("policy_kwargs", f"holds {key}={value[:80]} ({exc})") from exc
        elif isinstance(value, str):
            raise _refuse("policy_kwargs", f"holds {key}={value[:80]!r}, a value that has no readable form")
        else:
            kwargs[key] = value
    return kwargs


#: fields of SB3's ``data`` entry that only one of its algorithms writes (A2C has none of its own: it is the one
#: on-policy algorithm without PPO's)
_SB3_OWN_FIELDS: dict[str, frozenset[str]] = {
    "a2c": frozenset(),
    "ppo": frozenset({"clip_range", "n_epochs", "target_kl"}),
    "sac": frozenset({"target_entropy"}),
    "td3": frozenset({"policy_delay", "target_policy_noise", "target_noise_clip"}),
    "dqn": frozenset({"exploration_initial_eps", "exploration_final_eps", "exploration_fraction"}),
}
#: fields that every zip of the algorithm has
_SB3_REQUIRED_FIELDS: dict[str, frozenset[str]] = {
    "a2c": frozenset({"n_steps", "vf_coef", "gae_lambda"}),
    "ppo": frozenset({"clip_range", "n_epochs", "vf_coef"}),
    "sac": frozenset({"target_entropy", "buffer_size"}),
    "td3": frozenset({"policy_delay", "buffer_size"}),
    "dqn": frozenset({"exploration_fraction", "buffer_size"}),
}


def _check_sb3_algorithm(cls: type[BaseAlgorithm], document: Any, path: Any) -> None:
    """Refuse SB3's zip of another algorithm than ``cls`` (the zip does not name its algorithm: the fields that only
    one algorithm writes identify it)."""
    algorithm = next(k for k, v in SB3_ALGORITHMS.items() if v is cls)
    fields = set(document)
    others = [k for k, own in _SB3_OWN_FIELDS.items() if k != algorithm and own & fields]
    missing = sorted(_SB3_REQUIRED_FIELDS[algorithm] - fields)
    if others or missing:
        found = f"a {others[0].upper()} zip (it has {sorted(_SB3_OWN_FIELDS[others[0]] & fields)})" if others else None
        raise ValueError(
            f"{path}: this SB3 zip is {found or 'not a ' + cls.__name__ + ' zip'}"
            f"{f' and lacks {missing}' if missing else ''}: it cannot be loaded as {cls.__name__}; pass the "
            "algorithm that saved it as algo="
        )


def _sb3_data(
    document: Any, cls: type[BaseAlgorithm], env: Any, custom_objects: dict[str, Any]
) -> tuple[dict[str, Any], list[str]]:
    """The attributes of SB3's ``data`` entry rebuilt from its plain JSON and readable fields, never unpickled.

    :return: the attributes, and the pickled training-only entries reset to their defaults.
    """
    if not isinstance(document, dict):
        raise ValueError("SB3's data entry is not a JSON object")
    data: dict[str, Any] = {}
    reset, refused = [], []
    for key, value in document.items():
        if key in custom_objects or key in _SB3_REBUILT:
            continue
        if not (isinstance(value, dict) and ":serialized:" in value):
            data[key] = value
        elif key == "policy_class":
            data[key] = _identify_class(value, list(dict.fromkeys(cls.policy_aliases.values())), key)
        elif key in ("observation_space", "action_space"):
            data[key] = _rebuild_space(value, key, getattr(env, key, None))
        elif key in _SB3_BUFFERS:
            data[key] = _identify_class(value, _SB3_BUFFERS[key], key)
        elif key in _SB3_SCHEDULES:
            data[key] = _rebuild_schedule(value, key)
        elif key == "policy_kwargs":
            data[key] = _rebuild_policy_kwargs(value)
        elif key in _SB3_TRAINING_ONLY:
            reset.append(key)
        else:
            refused.append(key)
    if refused:
        raise UnsafeCheckpointError(
            f"SB3's data entry stores {sorted(refused)} only pickled, with no readable form this loader rebuilds; "
            "pass them with custom_objects={...}, or trust_remote_code=True if you trust the file's source"
        )
    kwargs = data.get("policy_kwargs", {})
    if not isinstance(kwargs, dict):
        raise ValueError(f"SB3's data entry 'policy_kwargs' is {type(kwargs).__name__}, not a dict")
    net_arch = kwargs.get("net_arch")
    if isinstance(net_arch, list) and net_arch and isinstance(net_arch[0], dict):  # as SB3's load: legacy form
        kwargs["net_arch"] = net_arch[0]
    return data, reset


# -------------------------------------------------------------------------------------------------------- loader
def _resolve_algorithm(algo: str | type[BaseAlgorithm] | None) -> type[BaseAlgorithm] | None:
    if algo is None or isinstance(algo, type):
        return algo
    if not isinstance(algo, str):
        raise ValueError(f"algo={algo!r} is neither an algorithm class nor a name")
    if algo.lower() in SB3_ALGORITHMS:
        return SB3_ALGORITHMS[algo.lower()]
    try:
        return get_algorithm(algo)
    except ValueError as exc:
        raise ValueError(f"{exc}, or one of SB3's {', '.join(SB3_ALGORITHMS)}") from None


def _pickled_names(document: Any) -> list[str]:
    if document is None:
        return []
    if not isinstance(document, dict):
        return ["data"]
    return sorted(k for k, v in document.items() if isinstance(v, dict) and ":serialized:" in v)


def load_checkpoint(
    path: str | pathlib.Path | Any,
    algo: str | type[BaseAlgorithm] | None = None,
    env: GymEnv | None = None,
    device: str = "auto",
    trust_remote_code: bool = False,
    custom_objects: dict[str, Any] | None = None,
    force_reset: bool = True,
    max_entry_bytes: int | None = None,
    **kwargs: Any,
) -> BaseAlgorithm:
    """Load a checkpoint without running code from it, within bounded memory.

    - A zip of this package: the model is rebuilt from its pickle-free state (:data:`STATE_ENTRY`) and its
      ``.pth`` weights.
    - A zip of SB3's own PPO, A2C, SAC, TD3 or DQN (``algo=`` required: the zip does not name its algorithm) with
      their standard policies: rebuilt from the plain JSON of SB3's ``data`` entry and the readable fields SB3
      writes beside each pickled value (spaces, policy class, schedules, buffer classes, ``policy_kwargs`` that
      hold torch classes). Pickled entries that only continued training reads (``train_freq``, ``action_noise``,
      ``_last_obs``, the episode-info buffers) are reset to the defaults, with a warning; anything else that has
      no exact readable form (a custom policy or features extractor, a function schedule, a space whose bounds
      are printed inexactly, unless ``env`` has the same space) is refused with an
      :class:`UnsafeCheckpointError` that names it.

    SB3's zip of another algorithm than ``algo`` (told by the fields only one algorithm writes, e.g. PPO's
    ``clip_range``) is refused. Where training writes (``tensorboard_log``, a custom logger) is never taken from
    the file: pass ``tensorboard_log=`` as a keyword argument. Non-finite weights, non-finite running statistics or
    negative variances, and optimizer states that are not one (or whose tensors, each shared reference counted, do
    not fit the weights cap) are refused.

    SB3's pickled values are never unpickled; weights are read with ``torch.load(weights_only=True)`` from torch's
    zip format only. Before anything is allocated, entry sizes are capped (:data:`MAX_JSON_ENTRY_BYTES`,
    :data:`MAX_WEIGHTS_BYTES`, raised with ``max_entry_bytes``), JSON nesting is capped, weights containers are
    bounded, and the policy the state declares is built on the meta device and compared with the weights' shapes.

    :param path: the ``.zip`` (path or file object).
    :param algo: the algorithm class or name (this package's registry, or ``"ppo"``, ``"a2c"``, ``"sac"``,
        ``"td3"``, ``"dqn"``); default: the one the checkpoint names. A mismatch is an error.
    :param env: the env to run the model on (its spaces are checked against the checkpoint's).
    :param device: torch device.
    :param trust_remote_code: allow unpickling (hands what cannot be loaded pickle-free to SB3's ``load``; only
        for files from a source you trust).
    :param custom_objects: attribute values that replace the checkpoint's (also fills values it could not
        store pickle-free).
    :param force_reset: with ``env``, reset it before training continues (as SB3's ``load``).
    :param max_entry_bytes: raise both size caps (one JSON entry; all weights together) to this many bytes.
    :param kwargs: attributes to change on the loaded model (as SB3's ``load``).
    :return: the model.
    :raises UnsafeCheckpointError: when loading needs unpickling and ``trust_remote_code`` is False.
    :raises CheckpointTooLargeError: for an entry over its cap.
    :raises ValueError: for a file that is not a checkpoint, a corrupted or malformed one, weights that do not fit
        the declared model, or a mismatched algorithm or env.
    """
    cls = _resolve_algorithm(algo)
    custom_objects = dict(custom_objects or {})
    if max_entry_bytes is not None and not (type(max_entry_bytes) is int and max_entry_bytes > 0):
        raise ValueError(f"max_entry_bytes={max_entry_bytes!r} must be a positive int")
    json_cap = MAX_JSON_ENTRY_BYTES if max_entry_bytes is None else max_entry_bytes
    weights_cap = MAX_WEIGHTS_BYTES if max_entry_bytes is None else max_entry_bytes
    file = open_path(path, "r", verbose=0, suffix="zip")
    try:
        try:
            with zipfile.ZipFile(file) as archive:
                document = read_state_entry(archive, json_cap)
                sb3_data = None
                if document is None and "data" in archive.namelist():
                    sb3_data = _parse_json(_read_entry(archive, "data", json_cap, "JSON entries"), "data")
                plain = document is not None or cls in SB3_ALGORITHMS.values()
                params, variables = _read_weights(archive, device, weights_cap) if plain else ({}, None)
        except zipfile.BadZipFile as exc:
            raise ValueError(f"{path} is not a checkpoint (not a zip file)") from exc
    finally:
        if isinstance(path, (str, pathlib.Path)):
            file.close()
        else:
            file.seek(0)

    if document is None:
        if cls in SB3_ALGORITHMS.values() and cls is not None:
            try:
                data, reset = _sb3_data(sb3_data, cls, env, custom_objects)
            except UnsafeCheckpointError as exc:
                if not trust_remote_code:
                    raise UnsafeCheckpointError(f"{path}: {exc}") from exc
                return cls.load(
                    path, env=env, device=device, custom_objects=custom_objects, force_reset=force_reset, **kwargs
                )
            _check_sb3_algorithm(cls, sb3_data, path)  # (after _sb3_data: a policy class of another one is named)
            model = _load_plain(
                path, cls, data, custom_objects, params, variables, env, device, force_reset, kwargs, weights_cap
            )
            if env is not None and force_reset:  # SB3's load resets these too
                reset = [k for k in reset if k not in ("_last_obs", "_last_episode_starts", "_last_original_obs")]
            reset = [k for k in reset if k not in ("ep_info_buffer", "ep_success_buffer")]  # logging statistics only
            if reset:
                warnings.warn(
                    f"{path}: SB3 stores {sorted(reset)} only pickled; they are reset to {cls.__name__}'s defaults "
                    "(predictions are unaffected; pass them with custom_objects={...} to continue training as saved)",
                    stacklevel=2,
                )
            return model
        if not trust_remote_code:
            raise UnsafeCheckpointError(
                f"{path} has no pickle-free state ({STATE_ENTRY}): it was not saved by sb3_policysearch, and SB3's "
                f"load would unpickle its entries {_pickled_names(sb3_data)}, which runs code from the file. "
                f"Only SB3's {', '.join(SB3_ALGORITHMS)} zips load pickle-free (pass algo=). Pass "
                "trust_remote_code=True only if you trust its source."
            )
        if cls is None:
            raise ValueError(f"{path} does not name its algorithm: pass algo=")
        return cls.load(path, env=env, device=device, custom_objects=custom_objects, force_reset=force_reset, **kwargs)

    saved = str(document.get("algorithm", ""))
    if cls is None:
        cls = get_algorithm(saved)
    elif cls.__name__.lower() != saved:
        raise ValueError(
            f"{path} holds a {str(document.get('class'))[:40]} model ({saved[:40]!r}); it cannot be loaded as "
            f"{cls.__name__}"
        )
    unencoded = document.get("unencoded", {})
    missing = {k: str(v)[:200] for k, v in unencoded.items() if k not in custom_objects}
    if missing:
        if not trust_remote_code:
            raise UnsafeCheckpointError(
                f"{path} stores {sorted(missing)} only pickled ({'; '.join(f'{k}: {v}' for k, v in missing.items())}). "
                "Pass them with custom_objects={...}, or trust_remote_code=True if you trust the file's source."
            )
        return cls.load(path, env=env, device=device, custom_objects=custom_objects, force_reset=force_reset, **kwargs)
    data = {}
    for name, value in document.get("attributes", {}).items():
        if name in custom_objects:
            continue
        where = f"{path}: {STATE_ENTRY} attribute {name!r}"
        try:
            data[name] = decode(value, where)
        except (TypeError, KeyError, AttributeError, ImportError, OverflowError, RecursionError) as exc:
            raise ValueError(f"{where} cannot be read ({exc!r})") from exc
    return _load_plain(
        path, cls, data, custom_objects, params, variables, env, device, force_reset, kwargs, weights_cap
    )


def _load_plain(
    path: Any,
    cls: type[BaseAlgorithm],
    data: dict[str, Any],
    custom_objects: dict[str, Any],
    params: dict[str, Any],
    variables: dict[str, Any] | None,
    env: GymEnv | None,
    device: str,
    force_reset: bool,
    kwargs: dict[str, Any],
    weights_cap: int = MAX_WEIGHTS_BYTES,
) -> BaseAlgorithm:
    """Check the declared model against the weights, then build it (every failure a ValueError naming ``path``)."""
    merged = {**data, **custom_objects}
    try:
        _check_finite_weights(params)
        _check_declared_model(cls, merged, params)
        return _build(cls, data, custom_objects, params, variables, env, device, force_reset, kwargs, weights_cap)
    except (AttributeError, TypeError, KeyError, IndexError, AssertionError, MemoryError, OverflowError) as exc:
        raise ValueError(f"{path}: the checkpoint's state does not describe a {cls.__name__} model ({exc!r})") from exc
    except (UnsafeCheckpointError, CheckpointTooLargeError):
        raise
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def _check_optimizer_state(name: str, state: Any, optimizer: th.optim.Optimizer, limit: int) -> None:
    """Refuse an optimizer state that torch's ``Optimizer.load_state_dict`` would expand: it must be
    ``{"state": {int: {str: tensor | number}}, "param_groups": [...]}`` whose per-parameter tensors are shaped like
    their parameter (or are 0-d, as Adam's ``step``), and the bytes those tensors take once cast to their
    parameter's dtype, each reference counted (torch casts every reference separately), must fit ``limit``."""
    entry = f"the weights entry {name + '.pth'!r}"
    if not (isinstance(state, dict) and set(state) == {"state", "param_groups"}):
        keys = sorted(map(str, state))[:8] if isinstance(state, dict) else type(state).__name__
        raise ValueError(f"{entry} is not an optimizer state dict (keys {keys}, not ['param_groups', 'state'])")
    groups, per_param = state["param_groups"], state["state"]
    if not (isinstance(groups, list) and all(isinstance(g, dict) for g in groups)):
        raise ValueError(f"{entry}: 'param_groups' is not a list of dicts")
    ids: list[Any] = []
    for group in groups:
        indices = group.get("params")
        if not (isinstance(indices, list) and all(type(i) is int for i in indices)):
            raise ValueError(f"{entry}: a param group's 'params' is not a list of ints")
        for key, value in group.items():
            plain = value is None or isinstance(value, (bool, int, float, str))
            numbers = isinstance(value, (list, tuple)) and all(isinstance(v, (int, float)) for v in value)
            scalar = isinstance(value, th.Tensor) and value.numel() <= 1
            if key != "params" and not (plain or numbers or scalar):
                raise ValueError(f"{entry}: the param group option {str(key)[:40]!r} is not a number")
        ids.extend(indices)
    parameters = [p for group in optimizer.param_groups for p in group["params"]]
    if len(ids) != len(parameters) or len(set(ids)) != len(ids):
        raise ValueError(
            f"{entry} holds the state of {len(ids)} parameters (ids {str(ids)[:60]}), the model's optimizer has "
            f"{len(parameters)}"
        )
    by_id = dict(zip(ids, parameters, strict=True))
    if not isinstance(per_param, dict):
        raise ValueError(f"{entry}: 'state' is not a dict")
    total = 0
    for index, values in per_param.items():
        if type(index) is not int or index not in by_id or not isinstance(values, dict):
            raise ValueError(f"{entry}: 'state' must map the ids of its param groups to dicts, not {str(index)[:40]!r}")
        parameter = by_id[index]
        for key, value in values.items():
            if not isinstance(key, str):
                raise ValueError(f"{entry}: parameter {index}'s state has a key {str(key)[:40]!r} that is not a str")
            if isinstance(value, th.Tensor):
                if value.is_sparse or value.layout != th.strided:
                    raise ValueError(f"{entry}: parameter {index}'s {key!r} is a {value.layout} tensor, not dense")
                if value.ndim != 0 and value.shape != parameter.shape:
                    raise ValueError(
                        f"{entry}: parameter {index}'s {key!r} has shape {tuple(value.shape)}, the parameter "
                        f"{tuple(parameter.shape)}: not the state of this optimizer"
                    )
                total += value.numel() * max(value.element_size(), parameter.element_size())
            elif not isinstance(value, (int, float)):
                raise ValueError(
                    f"{entry}: parameter {index}'s {str(key)[:40]!r} is a {type(value).__name__}, not a tensor or a "
                    "number"
                )
    if total > limit:
        raise CheckpointTooLargeError(
            f"{entry} expands to {total} bytes of optimizer state (each shared reference counted), over the cap of "
            f"{limit} bytes for the weights; pass max_entry_bytes= to load_checkpoint if you trust its source"
        )


def _check_finite_weights(params: dict[str, Any]) -> None:
    """Refuse non-finite values in the weights (a NaN weight makes every action NaN)."""
    for entry, tensors in params.items():
        if not isinstance(tensors, dict) or entry.endswith("optimizer"):
            continue
        for key, value in tensors.items():
            floating = isinstance(value, th.Tensor) and (value.is_floating_point() or value.is_complex())
            if floating and not bool(th.isfinite(value).all()):
                raise ValueError(
                    f"the weights entry {entry + '.pth'!r}: {str(key)[:80]!r} holds non-finite values (NaN or inf); "
                    "the checkpoint is corrupted"
                )


def _build(
    cls: type[BaseAlgorithm],
    data: dict[str, Any],
    custom_objects: dict[str, Any],
    params: dict[str, Any],
    pytorch_variables: dict[str, Any] | None,
    env: GymEnv | None,
    device: str,
    force_reset: bool,
    kwargs: dict[str, Any],
    weights_cap: int = MAX_WEIGHTS_BYTES,
) -> BaseAlgorithm:
    """SB3's ``load`` procedure on decoded attributes (construct without setup, update, setup, set weights).

    Attributes read from the file must be instance attributes that the constructor sets (so that a file cannot
    replace a method); ``custom_objects`` and ``kwargs`` come from the caller and are not restricted.
    """
    # paths where training writes are the caller's choice, never the file's (pass them as kwargs)
    data = {k: v for k, v in data.items() if k not in _NOT_FROM_FILE}
    data = {**data, **custom_objects}
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, BasePolicy)):
        raise ValueError(f"the checkpoint's policy_class {policy_class!r} is not an SB3 policy class")
    if "observation_space" not in data or "action_space" not in data:
        raise ValueError("the checkpoint has no observation_space/action_space")
    if not isinstance(data.get("policy_kwargs", {}), dict):
        raise ValueError(f"the checkpoint's policy_kwargs {data.get('policy_kwargs')!r} is not a dict")
    if "policy_kwargs" in data:  # (a copy: the dict may be the caller's, from custom_objects)
        data["policy_kwargs"] = {k: v for k, v in data["policy_kwargs"].items() if k != "device"}
    if env is not None:
        env = cls._wrap_env(env, data.get("verbose", 0))
        check_for_correct_spaces(env, data["observation_space"], data["action_space"])
        if force_reset:
            data["_last_obs"] = None
        data["n_envs"] = env.num_envs
    model = cls(policy=policy_class, env=env, device=device, _init_setup_model=False)  # type: ignore[call-arg]
    constructed = set(vars(model)) | _ENV_ATTRIBUTES
    for name in data:
        if name not in custom_objects and (name not in constructed or shadows_class_member(type(model), name)):
            raise ValueError(
                f"the checkpoint sets {str(name)[:80]!r}, which is not an attribute of a {cls.__name__} model"
            )
    model.__dict__.update(data)
    model.__dict__.update(kwargs)
    model._setup_model()
    for name, state in params.items():
        target: Any = model
        for part in name.split("."):
            target = getattr(target, part, None)
        if isinstance(target, th.optim.Optimizer):
            _check_optimizer_state(name, state, target, weights_cap)
    try:
        model.set_parameters(params, exact_match=True, device=device)
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"the checkpoint's weights do not fit the model its state describes: {exc}") from exc
    if pytorch_variables is not None:
        for name, variable in pytorch_variables.items():
            if variable is None:  # as SB3's load: the variables by name
                continue
            target = getattr(model, name.split(".")[0], None)
            if not (isinstance(variable, th.Tensor) and isinstance(target, th.Tensor)):
                raise ValueError(f"the checkpoint's pytorch variable {name!r} does not fit the model")
            recursive_setattr(model, f"{name}.data", variable.data)
    if getattr(model, "use_sde", False):
        model.policy.reset_noise()  # type: ignore[operator]
    return model
