"""``python -m sb3_policysearch.train``: rl_zoo3's training command line with every algorithm of the package.

Same flags as ``python -m rl_zoo3.train`` (``--algo``, ``--env``, ``-conf``, ``-n``, ``--seed``, ``--eval-freq``,
``--save-freq``, ``-f logs/``, ``-optimize``, ``--n-trials``, ...); without ``-conf`` an algorithm of this package
reads the shipped ``zoo_configs/<algo>.yml``. Runs land in rl-zoo's ``logs/<algo>/<env>_<n>/`` layout, with the
normalisation statistics also as a pickle-free ``vec_normalize.json``. ``-i model.zip`` (continue training)
loads the model with :func:`sb3_policysearch.hub.load_checkpoint` and its statistics from ``vec_normalize.json``;
``--trust-remote-code`` allows a checkpoint, ``vecnormalize.pkl`` or ``replay_buffer.pkl`` that needs
unpickling.
"""

from __future__ import annotations

import sys

from sb3_policysearch.zoo import train_main


def main(argv: list[str] | None = None) -> None:
    """Train (or optimise hyperparameters) as ``python -m rl_zoo3.train`` does.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    """
    train_main(sys.argv[1:] if argv is None else list(argv))


if __name__ == "__main__":
    main()
