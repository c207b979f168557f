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
import pathlib
import shutil
import tempfile
import warnings
import zipfile
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.type_aliases import GymEnv
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from sb3_policysearch.common.checkpoint import UnsafeCheckpointError, load_checkpoint
from sb3_policysearch.common.safe_state import decode, encode

__all__ = [
    "UnsafeCheckpointError",
    "env_name",
    "fetch_file",
    "load_checkpoint",
    "load_from_hub",
    "load_vec_normalize",
    "model_name",
    "package_to_hub",
    "push_to_hub",
    "read_plain_yaml",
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


@functools.cache
def _plain_loader() -> type:
    """YAML's safe loader plus the one python tag rl-zoo writes (``OrderedDict`` of its configs), as a dict."""
    import yaml

    class PlainLoader(yaml.SafeLoader):
        pass

    def ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict[str, Any]:
        if not isinstance(node, yaml.SequenceNode):
            raise ValueError("an OrderedDict tag without a list of pairs")
        (pairs,) = loader.construct_sequence(node, deep=True)
        return {str(k): v for k, v in pairs}

    PlainLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", ordered_dict)
    return PlainLoader


def read_plain_yaml(path: str | pathlib.Path) -> Any:
    """Read an rl-zoo YAML file as plain data (no python objects; rl-zoo's ``OrderedDict`` becomes a dict).

    :param path: the file.
    :return: the data.
    :raises ValueError: when it holds another python tag (which rl_zoo3's unsafe loader would execute).
    """
    import yaml

    try:
        return yaml.load(pathlib.Path(path).read_text(), Loader=_plain_loader())
    except yaml.constructor.ConstructorError as exc:
        raise ValueError(f"{path} holds a python object ({exc.problem}); only plain YAML is read") from exc
    except (yaml.YAMLError, AssertionError, TypeError, ValueError) as exc:
        raise ValueError(f"{path} is not a valid rl-zoo YAML file ({exc})") from exc


def _vec_normalize_state(vec_normalize: VecNormalize) -> dict[str, Any]:
    keys = ("obs_rms", "ret_rms", "clip_obs", "clip_reward", "norm_obs", "norm_reward", "gamma", "epsilon")
    state = {k: getattr(vec_normalize, k) for k in keys}
    state["norm_obs_keys"] = getattr(vec_normalize, "norm_obs_keys", None)
    return {"format": "sb3_policysearch.vec_normalize", "state": encode(state)}


def load_vec_normalize(path: str | pathlib.Path, venv: VecEnv) -> VecNormalize:
    """Wrap ``venv`` in a ``VecNormalize`` with the statistics of a ``vec_normalize.json`` (frozen, returns not
    normalised: for evaluation).

    :param path: the JSON file written by :func:`package_to_hub`.
    :param venv: the env to wrap.
    :return: the wrapped env.
    """
    return _frozen_vec_normalize(json.loads(pathlib.Path(path).read_text()), venv, str(path))


def _frozen_vec_normalize(document: dict[str, Any], venv: VecEnv, where: str) -> VecNormalize:
    """The ``VecNormalize`` of a :func:`_vec_normalize_state` document around ``venv``, frozen."""
    if document.get("format") != "sb3_policysearch.vec_normalize":
        raise ValueError(f"{where} is not a vec_normalize.json written by sb3_policysearch")
    state = decode(document["state"])
    wrapped = VecNormalize(
        venv,
        training=False,
        norm_obs=state["norm_obs"],
        norm_reward=False,
        clip_obs=state["clip_obs"],
        clip_reward=state["clip_reward"],
        gamma=state["gamma"],
        epsilon=state["epsilon"],
        norm_obs_keys=state["norm_obs_keys"],
    )
    wrapped.obs_rms, wrapped.ret_rms = state["obs_rms"], state["ret_rms"]
    return wrapped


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
        for _ in range(length + 1):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, _, _ = recorder.step(action)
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
    return _frozen_vec_normalize(_vec_normalize_state(source), venv, "the training VecNormalize")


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
        with zipfile.ZipFile(out / METRICS_FILE, "w") as archive:
            for item in sorted(run.glob("*.csv")) + sorted(run.glob("evaluations.npz")):
                archive.write(item, arcname=item.name)
    if not isinstance(args, dict):
        args = {}
    args.setdefault("env_kwargs", None)  # rl_zoo3's enjoy reads this key
    if env_kwargs is None:
        env_kwargs = args["env_kwargs"] or {}
    (out / CONFIG_FILE).write_text(yaml.safe_dump(config))
    (out / ARGS_FILE).write_text(yaml.safe_dump(args))
    (out / ENV_KWARGS_FILE).write_text(yaml.safe_dump(env_kwargs))

    eval_env: VecEnv = make_vec_env(env_id, n_envs=1, seed=seed, env_kwargs=env_kwargs)
    normalize = model.get_vec_normalize_env()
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
        (out / VEC_NORMALIZE_JSON).write_text(json.dumps(_vec_normalize_state(normalize)))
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
