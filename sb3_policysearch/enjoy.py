"""``python -m sb3_policysearch.enjoy``: rl_zoo3's enjoy command line with every algorithm of the package.

Same flags as ``python -m rl_zoo3.enjoy`` (``--algo``, ``--env``, ``-f logs/``, ``--exp-id``, ``-n``,
``--no-render``, ``--load-best``, ...). Models are loaded with :func:`sb3_policysearch.hub.load_checkpoint`
(nothing unpickled); ``--trust-remote-code`` allows checkpoints that need unpickling (e.g. of SB3's own
algorithms). rl_zoo3 itself still reads the run's ``config.yml`` and ``vecnormalize.pkl`` with its own loaders:
``python -m sb3_policysearch.load_from_hub`` writes those files anew from checked, plain data.
"""

from __future__ import annotations

import sys

from sb3_policysearch.zoo import pop_flag, register_env_of, register_with_zoo, run_zoo_command


def main(argv: list[str] | None = None) -> None:
    """Run a trained agent as ``python -m rl_zoo3.enjoy`` does.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    """
    args, trust = pop_flag(sys.argv[1:] if argv is None else list(argv), "--trust-remote-code")
    register_with_zoo(safe_load=True, trust_remote_code=trust)
    register_env_of(args)
    from rl_zoo3.enjoy import enjoy

    run_zoo_command(enjoy, args)


if __name__ == "__main__":
    main()
