"""Running observation statistics: exact moments, masks, shared keys."""

import numpy as np
import pytest
from gymnasium import spaces

from sb3_policysearch.common.normalization import ObsNormalizer


def test_moments_equal_the_batch_moments_of_all_unmasked_rows():
    rng = np.random.default_rng(0)
    norm = ObsNormalizer(spaces.Box(-np.inf, np.inf, (3,)))
    seen = []
    for _ in range(3):  # three generations
        for _ in range(20):
            obs = rng.normal(2.0, 3.0, (5, 3)).astype(np.float32)
            mask = rng.uniform(size=5) < 0.7
            norm.accumulate(obs, mask)
            seen.append(obs[mask])
        norm.commit()
    data = np.concatenate(seen).astype(np.float64)
    np.testing.assert_allclose(norm.moments[None].mean, data.mean(0), rtol=1e-10)
    np.testing.assert_allclose(norm.moments[None].var, data.var(0), rtol=1e-8)
    assert norm.count == len(data)
    x = rng.normal(size=(4, 3)).astype(np.float32)
    expected = np.clip((x - data.mean(0)) / np.sqrt(data.var(0) + 1e-8), -10, 10)
    np.testing.assert_allclose(norm.normalize(x), expected, rtol=1e-5, atol=1e-5)


def test_shared_keys_keep_differences_meaningful():
    space = spaces.Dict(
        {
            "achieved_goal": spaces.Box(-np.inf, np.inf, (3,)),
            "desired_goal": spaces.Box(-np.inf, np.inf, (3,)),
            "observation": spaces.Box(-np.inf, np.inf, (2,)),
        }
    )
    norm = ObsNormalizer(space, shared=(("achieved_goal", "desired_goal"),))
    rng = np.random.default_rng(1)
    a, d = rng.normal(1.0, 0.1, (50, 3)), rng.normal(1.2, 0.2, (50, 3))
    norm.accumulate({"achieved_goal": a, "desired_goal": d, "observation": rng.normal(size=(50, 2))})
    norm.commit()
    both = np.concatenate([a, d])
    np.testing.assert_allclose(norm.moments["desired_goal"].var, both.var(0), rtol=1e-8)
    out = norm.normalize({"achieved_goal": a, "desired_goal": d, "observation": np.zeros((50, 2))})
    np.testing.assert_allclose(
        out["desired_goal"] - out["achieved_goal"], (d - a) / np.sqrt(both.var(0) + 1e-8), rtol=1e-4, atol=1e-5
    )
    with pytest.raises(ValueError, match="one shape"):
        ObsNormalizer(space, shared=(("achieved_goal", "observation"),))


def test_a_failed_commit_changes_no_group():
    """One group's totals overflow: the commit raises and no group's statistics move (none is merged before all
    are checked)."""
    space = spaces.Dict(
        {"a": spaces.Box(-np.inf, np.inf, (2,), np.float64), "b": spaces.Box(-np.inf, np.inf, (2,), np.float64)}
    )
    norm = ObsNormalizer(space)
    norm.accumulate({"a": np.array([[1.0, 2.0], [2.0, 3.0]]), "b": np.full((2, 2), 1e154)})
    with pytest.raises(ValueError, match="NaN or inf"):
        norm.commit()
    assert norm.moments["a"].count == norm.moments["b"].count == 0.0
    assert np.array_equal(norm.moments["a"].mean, np.zeros(2))
    norm.accumulate({"a": np.array([[1.0, 2.0]]), "b": np.array([[3.0, 4.0]])})  # (the failed batch was dropped)
    norm.commit()
    assert norm.moments["a"].count == 1.0 and np.array_equal(norm.moments["b"].mean, [3.0, 4.0])
