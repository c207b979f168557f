"""``python -m sb3_policysearch.load_from_hub``: download an agent into an RL Zoo log folder, checked and plain.

    python -m sb3_policysearch.load_from_hub --algo cem --env InvertedPendulum-v5 -orga ORG -f logs/
    python -m sb3_policysearch.enjoy --algo cem --env InvertedPendulum-v5 -f logs/

Unlike ``rl_zoo3.load_from_hub``, nothing is copied as downloaded: the model must load with
:func:`sb3_policysearch.hub.load_checkpoint` (no unpickling), ``config.yml`` / ``args.yml`` / ``env_kwargs.yml``
are read as plain, size-capped YAML, checked (:func:`sb3_policysearch.hub.sanitize_config`: ``normalize``,
``policy_kwargs``, ``replay_buffer_kwargs`` and ``monitor_kwargs`` strings, which rl_zoo3 ``eval``s, must be a
``dict(...)`` of literals and are written as plain mappings; wrappers must be known ones with known arguments in
range (:data:`sb3_policysearch.hub.WRAPPER_ARGUMENTS`); ``frame_stack`` and ``n_envs`` must be small integers) and
written anew; the normalisation statistics are
checked against the env and written as ``vec_normalize.json`` (and as the ``vecnormalize.pkl`` that rl_zoo3's own
enjoy reads); ``train_eval_metrics.zip`` is unpacked only within declared, capped sizes.
``repo`` may be a local folder (``-orga`` then names its parent), and ``HF_HUB_OFFLINE=1`` reads the local cache.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import shutil

import yaml

from sb3_policysearch.envs import ensure_registered
from sb3_policysearch.hub import (
    ARGS_FILE,
    CONFIG_FILE,
    ENV_KWARGS_FILE,
    METRICS_FILE,
    SAFE_WRAPPERS,
    VEC_NORMALIZE_JSON,
    VEC_NORMALIZE_PICKLE,
    UnsafeCheckpointError,
    extract_metrics,
    fetch_file,
    load_checkpoint,
    load_vec_normalize,
    model_name,
    read_plain_yaml,
    sanitize_config,
    save_vec_normalize,
)
from sb3_policysearch.hub import env_name as hub_env_name
from sb3_policysearch.zoo import RUN_VEC_NORMALIZE_JSON, RUN_VEC_NORMALIZE_PICKLE, TRUST_HELP, zoo_algorithm

__all__ = ["SAFE_WRAPPERS", "download", "main", "sanitize_config"]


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
    model = load_checkpoint(checkpoint, algo=zoo_algorithm(algo), trust_remote_code=trust_remote_code)
    env_name = hub_env_name(env_id)
    files = {}
    for filename in (CONFIG_FILE, ARGS_FILE, ENV_KWARGS_FILE):  # all read and checked before anything is written
        path = fetch_file(repo, filename, None, None, required=filename == CONFIG_FILE)
        data = read_plain_yaml(path) if path is not None else {}
        if filename == CONFIG_FILE and not trust_remote_code:
            data = sanitize_config(data, f"{repo}/{CONFIG_FILE}")
        if filename != CONFIG_FILE and not isinstance(data, dict | None):
            raise ValueError(f"{repo}/{filename} holds a {type(data).__name__}, not a mapping")
        if filename == ARGS_FILE:
            data = {**(data or {}), "env_kwargs": (data or {}).get("env_kwargs")}
        files[filename] = data
    normalize = None
    stats = fetch_file(repo, VEC_NORMALIZE_JSON, None, None, required=False)
    if stats is not None:
        normalize = load_vec_normalize(stats, make_vec_env(env_id, n_envs=1))
    else:
        pickled = fetch_file(repo, VEC_NORMALIZE_PICKLE, None, None, required=False)
        if pickled is not None and not trust_remote_code:
            raise UnsafeCheckpointError(
                f"{repo} holds its normalisation statistics only as {VEC_NORMALIZE_PICKLE}, and unpickling it runs "
                "code from the file (without them the model would be scored on raw observations). Pass "
                "--trust-remote-code if you trust the repository."
            )
        if pickled is not None:
            from stable_baselines3.common.vec_env import VecNormalize

            normalize = VecNormalize.load(str(pickled), make_vec_env(env_id, n_envs=1))
    if normalize is not None and isinstance(files[CONFIG_FILE], dict) and not files[CONFIG_FILE].get("normalize"):
        # a repository packaged without its config: the statistics are there, so enjoy must apply them
        files[CONFIG_FILE]["normalize"] = {"norm_obs": bool(normalize.norm_obs), "norm_reward": False}
    metrics = fetch_file(repo, METRICS_FILE, None, None, required=False)

    exp_id = exp_id or get_latest_run_id(os.path.join(folder, algo), env_name) + 1
    run = pathlib.Path(folder) / algo / f"{env_name}_{exp_id}"
    params = run / env_name
    params.mkdir(parents=True, exist_ok=False)
    try:
        model.save(run / f"{env_name}.zip")  # written anew: the downloaded zip's pickled entries are not copied
        for filename, data in files.items():
            (params / filename).write_text(yaml.safe_dump(data))
        if normalize is not None:
            save_vec_normalize(normalize, params / RUN_VEC_NORMALIZE_JSON)
            normalize.save(str(params / RUN_VEC_NORMALIZE_PICKLE))  # for rl_zoo3's own enjoy
        if metrics is not None:
            extract_metrics(metrics, run)
    except BaseException:
        shutil.rmtree(run, ignore_errors=True)  # no half run folder that enjoy would pick as the latest
        raise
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
    parser.add_argument("--trust-remote-code", action="store_true", help=TRUST_HELP)
    args = parser.parse_args(argv)
    ensure_registered(args.env)
    run = download(
        args.algo, args.env, args.organization, args.folder, args.repo_name, args.exp_id, args.trust_remote_code
    )
    print(f"Saved to {run}")
    return run


if __name__ == "__main__":
    main()
