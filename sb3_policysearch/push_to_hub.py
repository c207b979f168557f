"""``python -m sb3_policysearch.push_to_hub``: package an RL Zoo run (and upload it to the Hugging Face Hub).

    python -m sb3_policysearch.push_to_hub --algo cem --env InvertedPendulum-v5 -f logs/ -orga ORG
    python -m sb3_policysearch.push_to_hub --algo cem --env InvertedPendulum-v5 -f logs/ -orga ORG --no-push

The repository folder (``--local-dir``/``{algo}-{env}``, by default inside the run folder:
``logs/<algo>/<env>_<n>/hub/{algo}-{env}``) is written by :func:`sb3_policysearch.hub.package_to_hub`; without
``--no-push`` it is uploaded with :func:`sb3_policysearch.hub.push_to_hub`. The model is read with
``load_checkpoint`` and the run's normalisation statistics from its ``vec_normalize.json`` (written by
``python -m sb3_policysearch.train``); a run that has them only as ``vecnormalize.pkl`` (an older run) needs
``--trust-remote-code``.
"""

from __future__ import annotations

import argparse
import os
import pathlib

from sb3_policysearch.envs import ensure_registered
from sb3_policysearch.hub import env_name as hub_env_name
from sb3_policysearch.hub import load_checkpoint, load_vec_normalize, model_name, package_to_hub, push_to_hub
from sb3_policysearch.zoo import RUN_VEC_NORMALIZE_JSON, RUN_VEC_NORMALIZE_PICKLE, TRUST_HELP, zoo_algorithm


def main(argv: list[str] | None = None) -> pathlib.Path:
    """Package (and push) the latest (or ``--exp-id``) run of an algorithm on an env.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    :return: the repository folder.
    """
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", required=True)
    parser.add_argument("--env", required=True)
    parser.add_argument("-f", "--folder", default="logs", help="RL Zoo log folder")
    parser.add_argument("--exp-id", type=int, default=0, help="run number (0: the latest)")
    parser.add_argument("--load-best", action="store_true", help="package best_model.zip instead of the final one")
    parser.add_argument("-orga", "--organization", required=True, help="Hub user or organization")
    parser.add_argument("-name", "--repo-name", default=None, help="default: {algo}-{env}")
    parser.add_argument(
        "--local-dir", default=None, help="where the repository folder is written (default: <run folder>/hub)"
    )
    parser.add_argument("--no-push", action="store_true", help="only write the folder")
    parser.add_argument("--video-length", type=int, default=0, help="steps of replay.mp4 (0: none)")
    parser.add_argument("--n-eval-episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("-m", "--commit-message", default="Upload sb3_policysearch agent")
    parser.add_argument("--trust-remote-code", action="store_true", help=TRUST_HELP)
    args = parser.parse_args(argv)
    ensure_registered(args.env)

    from rl_zoo3.utils import get_latest_run_id

    env_name = hub_env_name(args.env)
    algo_folder = os.path.join(os.path.normpath(args.folder), args.algo)
    exp_id = args.exp_id or get_latest_run_id(algo_folder, env_name)
    run = pathlib.Path(algo_folder) / f"{env_name}_{exp_id}"
    checkpoint = run / ("best_model.zip" if args.load_best else f"{env_name}.zip")
    if not checkpoint.is_file():
        raise FileNotFoundError(f"no model at {checkpoint}: train it with python -m sb3_policysearch.train first")
    env = None
    stats, pickled = run / env_name / RUN_VEC_NORMALIZE_JSON, run / env_name / RUN_VEC_NORMALIZE_PICKLE
    if stats.is_file() or pickled.is_file():  # the run's normalisation statistics, written by its training
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import VecNormalize

        from sb3_policysearch.hub import UnsafeCheckpointError

        venv = make_vec_env(args.env, n_envs=1)
        if stats.is_file():
            env = load_vec_normalize(stats, venv, training=True)  # as saved; package_to_hub evaluates a frozen copy
        elif args.trust_remote_code:
            env = VecNormalize.load(str(pickled), venv)
        else:
            raise UnsafeCheckpointError(
                f"{pickled} holds the run's normalisation statistics only as a pickle, and unpickling it runs code "
                "from the file. Pass --trust-remote-code if it is a run you made (or trust)."
            )
    model = load_checkpoint(
        checkpoint, algo=zoo_algorithm(args.algo), env=env, trust_remote_code=args.trust_remote_code
    )
    name = args.repo_name or model_name(args.algo, args.env)
    repo_id = f"{args.organization}/{name}"
    folder = package_to_hub(
        model,
        args.env,
        pathlib.Path(args.local_dir or run / "hub") / name,
        algo=args.algo,
        log_path=run,
        repo_id=repo_id,
        n_eval_episodes=args.n_eval_episodes,
        video_length=args.video_length,
        seed=args.seed,
    )
    print(f"Packaged {checkpoint} as {folder}")
    if not args.no_push:
        print(f"Pushed to {push_to_hub(folder, repo_id, commit_message=args.commit_message)}")
    return folder


if __name__ == "__main__":
    main()
