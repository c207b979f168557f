"""Every example runs (tiny budgets) and returns what it prints; the command-line entry point covers every algorithm."""

import runpy
from pathlib import Path

import numpy as np
import pytest

import sb3_policysearch
from sb3_policysearch.__main__ import ALGOS
from sb3_policysearch.__main__ import main as cli_main
from sb3_policysearch.registry import get_algorithm

EXAMPLES = Path(__file__).parent.parent / "examples"


def _run(name, argv):
    module = runpy.run_path(str(EXAMPLES / name))
    return module["main"](argv)


def test_episodic_search_example():
    assert _run("episodic_search.py", ["--steps", "1500"]) > 0


def test_blackbox_example_reaches_the_target():
    assert _run("blackbox_search.py", ["--evaluations", "12000"]) <= 1e-8  # TR-CMA-ES: ~5k evaluations


def test_policy_gradient_example():
    trpo_return, gpomdp_steps = _run("policy_gradient.py", ["--steps", "2048"])
    assert np.isfinite(trpo_return) and gpomdp_steps >= 512


def test_contextual_example():
    assert np.isfinite(_run("contextual_reach.py", ["--steps", "800"]))


def test_share_checkpoint_example():
    assert np.isfinite(_run("share_checkpoint.py", ["--steps", "1000"]))


def test_cli_knows_every_algorithm(capsys):
    expected = {n.lower() for n in sb3_policysearch.__all__ if n.isupper() and n != "ALGORITHMS"}
    assert set(ALGOS) == expected
    with pytest.raises(ValueError, match="already registered"):
        sb3_policysearch.register_algorithm(sb3_policysearch.TRPO, "cem")
    with pytest.raises(ValueError, match="available: cem"):
        get_algorithm("nope")
    cli_main(["--algo", "nac", "--steps", "256", "--n-envs", "1", "--eval-episodes", "1"])
    assert "NAC MlpPolicy on InvertedPendulum-v5" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        cli_main(["--algo", "nope"])
