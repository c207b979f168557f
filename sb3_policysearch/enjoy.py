"""``python -m sb3_policysearch.enjoy``: play a trained agent of an RL Zoo log folder, with nothing from its files
run.

Same flags as ``python -m rl_zoo3.enjoy`` (``--algo``, ``--env``, ``-f logs/``, ``--exp-id``, ``-n``,
``--no-render``, ``--load-best``, ...), for this package's algorithms and rl_zoo3's (``ppo``, ``sac``, ``tqc``,
...). The model is loaded with :func:`sb3_policysearch.hub.load_checkpoint` (nothing unpickled), ``config.yml``
and ``args.yml`` are read as plain, checked YAML (:func:`sb3_policysearch.hub.sanitize_config`), and the
normalisation statistics come from ``vec_normalize.json`` (never ``vecnormalize.pkl``). ``--trust-remote-code``
restores rl_zoo3's own loading (SB3's ``load``, its unsafe YAML loader, the pickle), for runs you trust.
"""

from __future__ import annotations

import sys

from sb3_policysearch.zoo import enjoy_main


def main(argv: list[str] | None = None) -> None:
    """Run a trained agent as ``python -m rl_zoo3.enjoy`` does.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    """
    enjoy_main(sys.argv[1:] if argv is None else list(argv))


if __name__ == "__main__":
    main()
