"""``python -m sb3_policysearch``: train an algorithm on a built-in default and print its return.

Defaults: CEM with a linear policy on InvertedPendulum-v5 for 60k env steps. Every algorithm of the package is
available (``--algo trpo``); the default policy is ``LinearPolicy`` for the episodic ones, ``MlpPolicy`` for the
policy gradients and ``TimeVaryingLinearGaussianPolicy`` for MOTO.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_policysearch import ALGORITHMS as ALGOS
from sb3_policysearch.envs import ensure_registered
from sb3_policysearch.episodic import EpisodicAlgorithm

#: what ``--help`` prints above the flags (plain text: the module docstring is reStructuredText)
DESCRIPTION = """\
Train an algorithm of sb3_policysearch on an env, evaluate its mean (or deterministic) policy on a fresh env,
and print the return. The default is CEM with a linear policy on InvertedPendulum-v5 for 60k env steps.

examples:
  python -m sb3_policysearch
  python -m sb3_policysearch --algo trpo --env Pendulum-v1 --steps 100000
  python -m sb3_policysearch --algo cmaes --env Swimmer-v5 --n-envs 16 --seed 3

For configs, logs, hyperparameter search and the Hub, use python -m sb3_policysearch.train (the RL Zoo)."""


def main(argv: list[str] | None = None) -> float:
    """Train, evaluate the mean policy, print and return its mean return.

    :param argv: command-line arguments (default ``sys.argv``).
    :return: the mean evaluation return.
    """
    parser = argparse.ArgumentParser(
        prog="python -m sb3_policysearch",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--algo", choices=sorted(ALGOS), default="cem", help="algorithm (default: %(default)s)")
    parser.add_argument("--env", default="InvertedPendulum-v5", help="Gymnasium env id (default: %(default)s)")
    parser.add_argument(
        "--policy", default=None, help="policy (default: LinearPolicy for the episodic algorithms, else MlpPolicy)"
    )
    parser.add_argument("--steps", type=int, default=60_000, help="env steps of training (default: %(default)s)")
    parser.add_argument("--n-envs", type=int, default=8, help="envs stepped at once (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of training; evaluation uses seed + 10000")
    parser.add_argument(
        "--eval-episodes", type=int, default=10, help="episodes of the final evaluation (default: %(default)s)"
    )
    args = parser.parse_args(argv)
    ensure_registered(args.env)
    env = make_vec_env(args.env, n_envs=args.n_envs, seed=args.seed)
    algo = ALGOS[args.algo]
    episodic = issubclass(algo, EpisodicAlgorithm)
    # the episodic ones search a linear policy; the others take an MLP where they have one (MOTO: its own policy)
    own = "MlpPolicy" if "MlpPolicy" in algo.policy_aliases else next(iter(algo.policy_aliases))
    policy = args.policy or ("LinearPolicy" if episodic else own)
    model: Any = algo(policy, env, seed=args.seed, verbose=0)  # type: ignore[call-arg]  # every subclass has defaults
    start = time.perf_counter()
    model.learn(args.steps)
    elapsed = time.perf_counter() - start
    eval_env = make_vec_env(args.env, n_envs=1, seed=args.seed + 10_000)
    mean, std = evaluate_policy(model, eval_env, n_eval_episodes=args.eval_episodes, return_episode_rewards=False)
    assert isinstance(mean, float) and isinstance(std, float)
    updates = f"{model.n_generations} generations" if episodic else f"{model._n_updates} updates"
    print(
        f"{algo.__name__} {policy} on {args.env}: {model.num_timesteps} env steps in {elapsed:.1f}s, "
        f"{updates}; {'mean-policy' if episodic else 'deterministic-policy'} return {mean:.1f} +/- {std:.1f} "
        f"over {args.eval_episodes} episodes"
    )
    return float(mean)


if __name__ == "__main__":
    main()
