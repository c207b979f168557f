"""Checkpoint sharing: a pickle-free loader and Hugging Face Hub packaging in the rl-zoo / huggingface_sb3 layout.

- :func:`load_checkpoint` restores a model from the JSON state and the weights of a zip written by this package's
  ``save``, and refuses to unpickle anything unless the caller opts in (``trust_remote_code=True``).
- :func:`package_to_hub` writes a model repository folder: ``{algo}-{env}.zip``, ``config.yml``, ``args.yml``,
  ``env_kwargs.yml``, ``results.json``, ``train_eval_metrics.zip``, a ``README.md`` model card with model-index
  metadata, ``vec_normalize.json`` (and rl-zoo's ``vec_normalize.pkl``) when the env is normalised, and an
  optional ``replay.mp4``.
- :func:`push_to_hub` uploads such a folder; :func:`load_from_hub` downloads (or reads from the local cache, or a
  local folder) and loads through :func:`load_checkpoint`.

Built on ``huggingface_hub`` directly.
"""

from __future__ import annotations

import json
import pathlib
import zipfile
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.save_util import load_from_zip_file, open_path, recursive_setattr
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.utils import check_for_correct_spaces

from sb3_policysearch.common.safe_state import STATE_ENTRY, decode, read_state_entry
from sb3_policysearch.registry import get_algorithm

__all__ = ["UnsafeCheckpointError", "load_checkpoint"]


class UnsafeCheckpointError(ValueError):
    """Loading the checkpoint would unpickle (run code from) the file."""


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
        data = {k: v for k, v in decode(document["attributes"]).items() if k not in custom_objects}
    except (KeyError, TypeError, ValueError, AttributeError, ImportError) as exc:
        raise ValueError(f"{path}: the checkpoint's state cannot be read ({exc})") from exc
    data.update(custom_objects)
    try:
        _, params, pytorch_variables = load_from_zip_file(path, load_data=False, device=device)
    except Exception as exc:  # torch's weights_only unpickler refuses anything but tensors and containers
        raise ValueError(f"{path}: the weights entries are not plain tensor files ({exc})") from exc
    finally:
        if not isinstance(path, (str, pathlib.Path)):
            path.seek(0)
    return _build(cls, data, params, pytorch_variables, env, device, force_reset, kwargs)


def _build(
    cls: type[BaseAlgorithm],
    data: dict[str, Any],
    params: dict[str, Any],
    pytorch_variables: dict[str, Any] | None,
    env: GymEnv | None,
    device: str,
    force_reset: bool,
    kwargs: dict[str, Any],
) -> BaseAlgorithm:
    """SB3's ``load`` procedure on decoded attributes (construct without setup, update, setup, set weights)."""
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, BasePolicy)):
        raise ValueError(f"the checkpoint's policy_class {policy_class!r} is not an SB3 policy class")
    if "observation_space" not in data or "action_space" not in data:
        raise ValueError("the checkpoint has no observation_space/action_space")
    data.get("policy_kwargs", {}).pop("device", None)
    if env is not None:
        env = cls._wrap_env(env, data.get("verbose", 0))
        check_for_correct_spaces(env, data["observation_space"], data["action_space"])
        if force_reset:
            data["_last_obs"] = None
        data["n_envs"] = env.num_envs
    model = cls(policy=policy_class, env=env, device=device, _init_setup_model=False)  # type: ignore[call-arg]
    model.__dict__.update(data)
    model.__dict__.update(kwargs)
    model._setup_model()
    try:
        model.set_parameters(params, exact_match=True, device=device)
    except (RuntimeError, ValueError) as exc:
        raise ValueError(f"the checkpoint's weights do not fit the model its state describes: {exc}") from exc
    if pytorch_variables is not None:
        for name, variable in pytorch_variables.items():
            if variable is not None:  # as SB3's load: the variables by name
                recursive_setattr(model, f"{name}.data", variable.data)
    if getattr(model, "use_sde", False):
        model.policy.reset_noise()  # type: ignore[operator]
    return model
