"""Checkpoints: the writer (SB3's zip plus the pickle-free state) and the loader that reads it back without
running code from the file.

- :func:`save_with_state` is what every algorithm's ``save`` calls: SB3's entries plus :data:`STATE_ENTRY`, the
  attributes in the typed JSON encoding of :mod:`sb3_policysearch.common.safe_state`.
- :func:`load_checkpoint` restores a model from that state and the ``.pth`` weights, and refuses to unpickle
  anything unless the caller opts in (``trust_remote_code=True``).

Both need only the core install (no pyyaml, no huggingface_hub); :mod:`sb3_policysearch.hub` re-exports them.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import pathlib
import tempfile
import zipfile
from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file, open_path, recursive_setattr
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import check_for_correct_spaces

from sb3_policysearch.common.safe_state import (
    FORMAT,
    FORMAT_VERSION,
    STATE_ENTRY,
    UnencodableError,
    decode,
    encode,
    shadows_class_member,
)
from sb3_policysearch.registry import get_algorithm
from sb3_policysearch.version import __version__

__all__ = [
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
        fd, temporary = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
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


def read_state_entry(archive: zipfile.ZipFile) -> dict[str, Any] | None:
    """The JSON document of :data:`STATE_ENTRY`, or None when the zip has none.

    :param archive: the open checkpoint.
    :return: the document.
    :raises ValueError: when the entry is not valid JSON or of another format or version.
    """
    if STATE_ENTRY not in archive.namelist():
        return None
    try:
        document = json.loads(archive.read(STATE_ENTRY).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"the checkpoint's {STATE_ENTRY} entry is corrupted (not valid JSON: {exc})") from exc
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        raise ValueError(f"the checkpoint's {STATE_ENTRY} entry is not an {FORMAT} document")
    if document.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"the checkpoint's state has format version {document.get('version')}; this sb3_policysearch reads "
            f"version {FORMAT_VERSION}: install the sb3_policysearch version that wrote it "
            f"({document.get('sb3_policysearch')})"
        )
    return document


#: attributes SB3's constructor sets only when it is given an env
_ENV_ATTRIBUTES = frozenset({"observation_space", "action_space", "n_envs"})


def _pickled_entries(archive: zipfile.ZipFile) -> list[str]:
    """Names of the ``data`` entry's values that SB3 stored as cloudpickle blobs (read as JSON, not unpickled)."""
    if "data" not in archive.namelist():
        return []
    try:
        data = json.loads(archive.read("data").decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return ["data"]
    return sorted(k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v)


def _resolve_algorithm(algo: str | type[BaseAlgorithm] | None) -> type[BaseAlgorithm] | None:
    if algo is None or isinstance(algo, type):
        return algo
    return get_algorithm(algo)


def load_checkpoint(
    path: str | pathlib.Path | Any,
    algo: str | type[BaseAlgorithm] | None = None,
    env: GymEnv | None = None,
    device: str = "auto",
    trust_remote_code: bool = False,
    custom_objects: dict[str, Any] | None = None,
    force_reset: bool = True,
    **kwargs: Any,
) -> BaseAlgorithm:
    """Load a checkpoint without running code from it.

    The model is rebuilt from the zip's pickle-free state (written by every algorithm of this package) and its
    ``.pth`` weights, read with ``torch.load(weights_only=True)``; SB3's pickled ``data`` entry is never
    unpickled. Checkpoints without that state (saved by SB3 itself, or holding a value with no pickle-free form,
    e.g. a context function) are refused unless ``trust_remote_code=True``, which hands them to SB3's ``load``.

    :param path: the ``.zip`` (path or file object).
    :param algo: the algorithm class or registry name (default: the one the checkpoint names); a mismatch is an
        error.
    :param env: the env to run the model on (its spaces are checked against the checkpoint's).
    :param device: torch device.
    :param trust_remote_code: allow unpickling (only for files from a source you trust).
    :param custom_objects: attribute values that replace the checkpoint's (also fills values it could not
        store pickle-free).
    :param force_reset: with ``env``, reset it before training continues (as SB3's ``load``).
    :param kwargs: attributes to change on the loaded model (as SB3's ``load``).
    :return: the model.
    :raises UnsafeCheckpointError: when loading needs unpickling and ``trust_remote_code`` is False.
    :raises ValueError: for a file that is not a checkpoint, a corrupted one, or a mismatched algorithm or env.
    """
    cls = _resolve_algorithm(algo)
    custom_objects = dict(custom_objects or {})
    file = open_path(path, "r", verbose=0, suffix="zip")
    try:
        try:
            with zipfile.ZipFile(file) as archive:
                document = read_state_entry(archive)
                pickled = _pickled_entries(archive) if document is None else []
        except zipfile.BadZipFile as exc:
            raise ValueError(f"{path} is not a checkpoint (not a zip file)") from exc
    finally:
        if isinstance(path, (str, pathlib.Path)):
            file.close()
        else:
            file.seek(0)

    if document is None:
        if not trust_remote_code:
            raise UnsafeCheckpointError(
                f"{path} has no pickle-free state ({STATE_ENTRY}): it was not saved by sb3_policysearch, and SB3's "
                f"load would unpickle its entries {pickled}, which runs code from the file. Pass "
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
            f"{path} holds a {document.get('class')} model ({saved!r}); it cannot be loaded as {cls.__name__}"
        )
    missing = {k: v for k, v in document.get("unencoded", {}).items() if k not in custom_objects}
    if missing:
        if not trust_remote_code:
            raise UnsafeCheckpointError(
                f"{path} stores {sorted(missing)} only pickled ({'; '.join(f'{k}: {v}' for k, v in missing.items())}). "
                "Pass them with custom_objects={...}, or trust_remote_code=True if you trust the file's source."
            )
        return cls.load(path, env=env, device=device, custom_objects=custom_objects, force_reset=force_reset, **kwargs)

    try:
        attributes = document["attributes"]
        data = {k: decode(v) for k, v in attributes.items() if k not in custom_objects}
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ValueError(f"{path}: the checkpoint's state cannot be read ({exc})") from exc
    try:
        _, params, pytorch_variables = load_from_zip_file(path, load_data=False, device=device)
    except Exception as exc:  # torch's weights_only unpickler refuses anything but tensors and containers
        raise ValueError(f"{path}: the weights entries are not plain tensor files ({exc})") from exc
    finally:
        if not isinstance(path, (str, pathlib.Path)):
            path.seek(0)
    try:
        return _build(cls, data, custom_objects, params, pytorch_variables, env, device, force_reset, kwargs)
    except (AttributeError, TypeError, KeyError, IndexError, AssertionError) as exc:
        raise ValueError(f"{path}: the checkpoint's state does not describe a {cls.__name__} model ({exc!r})") from exc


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
) -> BaseAlgorithm:
    """SB3's ``load`` procedure on decoded attributes (construct without setup, update, setup, set weights).

    Attributes read from the file must be instance attributes that the constructor sets (so that a file cannot
    replace a method); ``custom_objects`` and ``kwargs`` come from the caller and are not restricted.
    """
    data = {**data, **custom_objects}
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, BasePolicy)):
        raise ValueError(f"the checkpoint's policy_class {policy_class!r} is not an SB3 policy class")
    if "observation_space" not in data or "action_space" not in data:
        raise ValueError("the checkpoint has no observation_space/action_space")
    if not isinstance(data.get("policy_kwargs", {}), dict):
        raise ValueError(f"the checkpoint's policy_kwargs {data.get('policy_kwargs')!r} is not a dict")
    data.get("policy_kwargs", {}).pop("device", None)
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
            raise ValueError(f"the checkpoint sets {name!r}, which is not an attribute of a {cls.__name__} model")
    model.__dict__.update(data)
    model.__dict__.update(kwargs)
    model._setup_model()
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
