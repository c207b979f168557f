"""Parameter sharing: PettingZoo ParallelEnv copies as one VecEnv, against the env itself."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from sb3_policysearch import CEM
from sb3_policysearch.multiagent import ParameterSharingVecEnv
from tests.multiagent_envs import DyingAgents

mpe2 = pytest.importorskip("mpe2")
from mpe2 import simple_spread_v4  # noqa: E402


def spread():
    return simple_spread_v4.parallel_env(continuous_actions=True, max_cycles=5)


def test_slots_are_the_agents_of_each_copy_step_for_step():
    venv = ParameterSharingVecEnv(spread, n_envs=2)
    refs = [spread(), spread()]
    agents = refs[0].possible_agents
    assert venv.num_envs == 2 * len(agents)
    venv.seed(7)
    obs = venv.reset()
    ref_obs = [ref.reset(seed=7 + c)[0] for c, ref in enumerate(refs)]
    np.testing.assert_array_equal(obs, np.stack([o[a] for o in ref_obs for a in agents]))
    rng = np.random.default_rng(0)
    for t in range(12):  # through two truncations and automatic resets
        actions = rng.uniform(0, 1, size=(venv.num_envs, 5)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        for c, ref in enumerate(refs):
            step = ref.step({a: actions[c * len(agents) + k] for k, a in enumerate(agents)})
            ref_o, ref_r, _, ref_trunc, _ = step
            for k, a in enumerate(agents):
                slot = c * len(agents) + k
                assert rewards[slot] == pytest.approx(ref_r[a], rel=1e-6)
                if ref_trunc[a]:
                    assert dones[slot] and infos[slot]["TimeLimit.truncated"]
                    np.testing.assert_array_equal(infos[slot]["terminal_observation"], ref_o[a])
                else:
                    assert not dones[slot]
                    np.testing.assert_array_equal(obs[slot], ref_o[a])
            if not ref.agents:  # as the wrapper: reset, unseeded, continuing the copy's generator
                reset_obs = ref.reset()[0]
                for k, a in enumerate(agents):
                    np.testing.assert_array_equal(obs[c * len(agents) + k], reset_obs[a])
        assert dones.any() == ((t + 1) % 5 == 0)


def test_seeds_repeat_and_differ():
    venv = ParameterSharingVecEnv(spread, n_envs=2)
    venv.seed(3)
    a = venv.reset()
    venv.seed(3)
    np.testing.assert_array_equal(venv.reset(), a)
    venv.seed(4)
    assert not np.array_equal(venv.reset(), a)
    n = len(venv.agents)
    assert not np.array_equal(a[:n], a[n:])  # copies get different seeds


def test_agent_death_pads_its_slot_until_the_copy_resets():
    venv = ParameterSharingVecEnv(DyingAgents, n_envs=1)
    venv.reset()
    act = np.array([[0.5], [0.25]], dtype=np.float32)
    _, r, d, info = venv.step(act)  # t = 1
    assert list(r) == [0.5, 0.25] and not d.any()
    obs, r, d, info = venv.step(act)  # t = 2: b terminates
    assert list(d) == [False, True] and info[1]["TimeLimit.truncated"] is False
    assert info[1]["terminal_observation"][0] == 2 and obs[1, 0] == 0
    obs, r, d, info = venv.step(act)  # t = 3: b pads
    assert list(r) == [0.5, 0.0] and not d.any() and info[1]["active"] is False and obs[1, 0] == 0
    obs, r, d, info = venv.step(act)  # t = 4: a truncated, the padding segment closes, the copy resets
    assert list(d) == [True, True] and info[0]["TimeLimit.truncated"] and info[1]["TimeLimit.truncated"]
    assert info[0]["terminal_observation"][0] == 4 and list(r) == [0.5, 0.0]
    assert list(obs[:, 0]) == [-1.0, -1.0] and venv._active.all()


class MixedSpaces(DyingAgents):
    def action_space(self, agent):
        return spaces.Box(-1, 1, (2 if agent == "b" else 1,), np.float32)


def test_env_method_runs_once_per_copy():
    venv = ParameterSharingVecEnv(DyingAgents, n_envs=2)
    venv.reset()
    venv.step(np.zeros((4, 1), dtype=np.float32))
    assert venv.get_attr("t") == [1, 1, 1, 1]
    venv.env_method("reset", indices=[0, 1, 3])  # slots 0 and 1 are copy 0, slot 3 copy 1: each copy reset once
    venv.envs[0].step({"a": np.zeros(1), "b": np.zeros(1)})
    assert venv.get_attr("t") == [1, 1, 0, 0]


def test_bad_input_gets_clear_errors():
    with pytest.raises(ValueError, match="needs the same spaces"):
        ParameterSharingVecEnv(MixedSpaces)
    # (episodic search now plays one candidate per copy: tests/test_swarm_training.py)
    assert CEM("MlpPolicy", ParameterSharingVecEnv(spread, n_envs=2))._parallel_candidates() == 2
