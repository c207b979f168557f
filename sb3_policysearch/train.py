"""``python -m sb3_policysearch.train``: rl_zoo3's training command line with every algorithm of the package.

Same flags as ``python -m rl_zoo3.train`` (``--algo``, ``--env``, ``-conf``, ``-n``, ``--seed``, ``--eval-freq``,
``--save-freq``, ``-f logs/``, ``-optimize``, ``--n-trials``, ...); without ``-conf`` an algorithm of this package
reads the shipped ``zoo_configs/<algo>.yml``. Runs land in rl-zoo's ``logs/<algo>/<env>_<n>/`` layout.
"""

from __future__ import annotations

import sys

from sb3_policysearch.zoo import register_env_of, register_with_zoo, run_zoo_command, with_default_config


def main(argv: list[str] | None = None) -> None:
    """Train (or optimise hyperparameters) as ``python -m rl_zoo3.train`` does.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    """
    register_with_zoo()
    from rl_zoo3.train import train

    args = with_default_config(sys.argv[1:] if argv is None else argv)
    register_env_of(args)
    run_zoo_command(train, args)


if __name__ == "__main__":
    main()
