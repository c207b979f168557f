"""The README's Python blocks run as written, and do what they say."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np

README = Path(__file__).parent.parent / "README.md"


def _python_blocks() -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


def test_the_readme_has_the_blocks_this_test_checks():
    blocks = _python_blocks()
    assert len(blocks) == 2 and "PGPE" in blocks[0] and "FetchReachDense" in blocks[1]


def test_library_block_learns_acts_and_saves(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(_python_blocks()[0], "README.md", "exec"), namespace)
    assert float(re.search(r"mean return (\d+)", out.getvalue()).group(1)) >= 900  # it balances
    action = namespace["action"]
    assert action.shape == namespace["env"].action_space.shape  # one observation in, one action out
    from sb3_policysearch import PGPE

    loaded = PGPE.load(tmp_path / "pgpe_pendulum.zip")
    obs = namespace["obs"]
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)


def test_registration_block_builds_fetch_with_sb3s_make_vec_env():
    namespace: dict = {}
    exec(compile(_python_blocks()[1], "README.md", "exec"), namespace)
    env = namespace["env"]
    assert env.num_envs == 4 and "desired_goal" in env.observation_space.spaces
    env.close()
