"""``python -m sb3_policysearch.record_video``: record a video of a trained agent of an RL Zoo log folder.

Same flags as ``python -m rl_zoo3.record_video`` (``--algo``, ``--env``, ``-f logs/``, ``-n``, ``-o``); the run
is loaded as ``python -m sb3_policysearch.enjoy`` loads it (nothing unpickled or evaluated unless
``--trust-remote-code``). MuJoCo renders off-screen with ``MUJOCO_GL=egl`` (or ``osmesa``) on a machine without
a display.
"""

from __future__ import annotations

import pathlib
import sys

from sb3_policysearch.zoo import record_video_main


def main(argv: list[str] | None = None) -> pathlib.Path:
    """Record a video of a trained agent as ``python -m rl_zoo3.record_video`` does.

    :param argv: command-line arguments (default ``sys.argv[1:]``).
    :return: the video folder.
    """
    return record_video_main(sys.argv[1:] if argv is None else list(argv))


if __name__ == "__main__":
    main()
