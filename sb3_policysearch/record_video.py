"""``python -m sb3_policysearch.record_video``: rl_zoo3's video recorder with every algorithm of the package.

Same flags as ``python -m rl_zoo3.record_video`` (``--algo``, ``--env``, ``-f logs/``, ``-n``, ``-o``); models
are loaded with :func:`sb3_policysearch.hub.load_checkpoint` (``--trust-remote-code`` to allow unpickling).
MuJoCo renders off-screen with ``MUJOCO_GL=egl`` (or ``osmesa``) on a machine without a display.
"""

from __future__ import annotations

import runpy
import sys

from sb3_policysearch.zoo import pop_flag, register_env_of, register_with_zoo, run_zoo_command


def main(argv: list[str] | None = None) -> None:
    """Record a video of a trained agent as ``python -m rl_zoo3.record_video`` does.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    """
    args, trust = pop_flag(sys.argv[1:] if argv is None else list(argv), "--trust-remote-code")
    register_with_zoo(safe_load=True, trust_remote_code=trust)
    register_env_of(args)
    run_zoo_command(lambda: runpy.run_module("rl_zoo3.record_video", run_name="__main__"), args)


if __name__ == "__main__":
    main()
