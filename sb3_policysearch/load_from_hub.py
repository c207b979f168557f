"""``python -m sb3_policysearch.load_from_hub``: download an agent into an RL Zoo log folder, checked and plain.

    python -m sb3_policysearch.load_from_hub --algo cem --env InvertedPendulum-v5 -orga ORG -f logs/
    python -m sb3_policysearch.enjoy --algo cem --env InvertedPendulum-v5 -f logs/

Unlike ``rl_zoo3.load_from_hub``, nothing is copied as downloaded: the model must load with
:func:`sb3_policysearch.hub.load_checkpoint` (no unpickling), ``config.yml`` / ``args.yml`` / ``env_kwargs.yml``
are read as plain YAML and written anew (rl_zoo3 reads them with its unsafe loader), ``normalize`` strings (which
rl_zoo3 ``eval``s) must be a ``dict(...)`` of literals, wrappers must come from known packages, and the
``vecnormalize.pkl`` that rl_zoo3's enjoy reads is written here from the repository's ``vec_normalize.json``.
``repo`` may be a local folder (``-orga`` then names its parent), and ``HF_HUB_OFFLINE=1`` reads the local cache.
"""

from __future__ import annotations

import argparse
import ast
import os
import pathlib
import zipfile
from typing import Any

import yaml

from sb3_policysearch.envs import ensure_registered
from sb3_policysearch.hub import (
    ARGS_FILE,
    CONFIG_FILE,
    ENV_KWARGS_FILE,
    METRICS_FILE,
    VEC_NORMALIZE_JSON,
    fetch_file,
    load_checkpoint,
    load_vec_normalize,
    model_name,
    read_plain_yaml,
)
from sb3_policysearch.hub import env_name as hub_env_name

#: wrappers a downloaded config may name (rl_zoo3 instantiates them with the config's arguments): ones that only
#: transform observations, actions or time, and write no files
SAFE_WRAPPERS = frozenset(
    {
        "gymnasium.wrappers.TimeLimit",
        "gymnasium.wrappers.ClipAction",
        "gymnasium.wrappers.RescaleAction",
        "gymnasium.wrappers.FlattenObservation",
        "gymnasium.wrappers.FrameStackObservation",
        "gymnasium.wrappers.GrayscaleObservation",
        "gymnasium.wrappers.ResizeObservation",
        "stable_baselines3.common.atari_wrappers.AtariWrapper",
        "rl_zoo3.wrappers.TimeFeatureWrapper",
        "rl_zoo3.wrappers.FrameSkip",
        "rl_zoo3.wrappers.HistoryWrapper",
        "rl_zoo3.wrappers.DelayedRewardWrapper",
        "stable_baselines3.common.vec_env.VecFrameStack",
        "stable_baselines3.common.vec_env.VecTransposeImage",
    }
)


def _literal_dict(text: str, key: str) -> dict[str, Any]:
    """``"dict(a=1, b=True)"`` (or a dict literal) as a dict, accepting literals only."""
    try:
        tree = ast.parse(text, mode="eval").body
        if isinstance(tree, ast.Call) and isinstance(tree.func, ast.Name) and tree.func.id == "dict" and not tree.args:
            return {str(k.arg): ast.literal_eval(k.value) for k in tree.keywords}
        value = ast.literal_eval(tree)
        if isinstance(value, dict):
            return value
    except (SyntaxError, ValueError) as exc:
        raise ValueError(f"the config's {key} {text!r} is not a dict of literals") from exc
    raise ValueError(f"the config's {key} {text!r} is not a dict of literals")


def _check_names(value: Any, key: str) -> None:
    items = [value] if isinstance(value, (str, dict)) else list(value) if isinstance(value, list) else [value]
    for item in items:
        names = list(item) if isinstance(item, dict) else [item]
        for name in names:
            if name not in SAFE_WRAPPERS:
                raise ValueError(
                    f"the config's {key} names {name!r}, which is not one of the wrappers a downloaded config may use "
                    f"({', '.join(sorted(SAFE_WRAPPERS))}); pass --trust-remote-code if you trust the repository"
                )


def sanitize_config(config: Any) -> dict[str, Any]:
    """Check a downloaded ``config.yml`` for what rl_zoo3 would execute, and return it as plain data.

    :param config: the data read by :func:`sb3_policysearch.hub.read_plain_yaml`.
    :return: the config, with ``normalize`` as a dict.
    :raises ValueError: for a ``normalize`` that is not a dict of literals, or a wrapper or callback that is not
        in :data:`SAFE_WRAPPERS`.
    """
    config = dict(config or {})
    if isinstance(config.get("normalize"), str):
        config["normalize"] = _literal_dict(config["normalize"], "normalize")
    for key in ("env_wrapper", "vec_env_wrapper", "callback"):
        if config.get(key) is not None:
            _check_names(config[key], key)
    return config


def download(
    algo: str,
    env_id: str,
    organization: str,
    folder: str,
    repo_name: str | None = None,
    exp_id: int = 0,
    trust_remote_code: bool = False,
) -> pathlib.Path:
    """Download ``organization/{algo}-{env}`` into ``folder/algo/{env}_{n}`` (rl-zoo layout), checked.

    :param algo: zoo key.
    :param env_id: Gymnasium id.
    :param organization: Hub user or organization (or the parent folder of a local repository).
    :param folder: the log folder.
    :param repo_name: default ``{algo}-{env}``.
    :param exp_id: run number (0: the next free one).
    :param trust_remote_code: load a checkpoint that needs unpickling, and skip the checks of the config.
    :return: the run folder.
    """
    from rl_zoo3.utils import get_latest_run_id
    from stable_baselines3.common.env_util import make_vec_env

    name = repo_name or model_name(algo, env_id)
    local = pathlib.Path(organization) / name
    repo = str(local) if local.is_dir() else f"{organization}/{name}"
    checkpoint = fetch_file(repo, f"{name}.zip", None, None)
    assert checkpoint is not None
    model = load_checkpoint(checkpoint, algo=algo, trust_remote_code=trust_remote_code)
    env_name = hub_env_name(env_id)
    exp_id = exp_id or get_latest_run_id(os.path.join(folder, algo), env_name) + 1
    run = pathlib.Path(folder) / algo / f"{env_name}_{exp_id}"
    params = run / env_name
    params.mkdir(parents=True, exist_ok=False)
    model.save(run / f"{env_name}.zip")  # written anew: the downloaded zip's pickled entries are not copied
    for filename in (CONFIG_FILE, ARGS_FILE, ENV_KWARGS_FILE):
        path = fetch_file(repo, filename, None, None, required=filename == CONFIG_FILE)
        data = read_plain_yaml(path) if path is not None else {}
        if filename == CONFIG_FILE and not trust_remote_code:
            data = sanitize_config(data)
        if filename == ARGS_FILE:
            data = {**(data if isinstance(data, dict) else {}), "env_kwargs": (data or {}).get("env_kwargs")}
        (params / filename).write_text(yaml.safe_dump(data))
    stats = fetch_file(repo, VEC_NORMALIZE_JSON, None, None, required=False)
    if stats is not None:
        load_vec_normalize(stats, make_vec_env(env_id, n_envs=1)).save(str(params / "vecnormalize.pkl"))
    metrics = fetch_file(repo, METRICS_FILE, None, None, required=False)
    if metrics is not None:
        with zipfile.ZipFile(metrics) as archive:
            for member in archive.namelist():
                plain = pathlib.PurePosixPath(member).name == member and member.endswith((".csv", ".npz"))
                if plain:
                    (run / member).write_bytes(archive.read(member))
    return run


def main(argv: list[str] | None = None) -> pathlib.Path:
    """Command line of :func:`download`.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    :return: the run folder.
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", required=True)
    parser.add_argument("--env", required=True)
    parser.add_argument("-orga", "--organization", required=True)
    parser.add_argument("-f", "--folder", default="logs")
    parser.add_argument("-name", "--repo-name", default=None)
    parser.add_argument("--exp-id", type=int, default=0, help="run number (0: the next free one)")
    parser.add_argument("--trust-remote-code", action="store_true", help="allow unpickling and unchecked configs")
    args = parser.parse_args(argv)
    ensure_registered(args.env)
    run = download(
        args.algo, args.env, args.organization, args.folder, args.repo_name, args.exp_id, args.trust_remote_code
    )
    print(f"Saved to {run}")
    return run


if __name__ == "__main__":
    main()
